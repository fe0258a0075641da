"""Goal patches: data beyond the walls, the patch solve against a global fine solve, evaluation,
symmetry, files, bad input and the CLI."""

import dataclasses
import zipfile

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from conftest import random_states

import srhc_pde
from srhc_pde import GoalPatch
from srhc_pde.cli import main
from srhc_pde.core.errors import ArgumentError, FieldFileError, GridError
from srhc_pde.core.grid import INTERIOR, classify_nodes
from srhc_pde.numerics.assembly import build_system
from srhc_pde.core.patch import SIDES, covered
from srhc_pde.numerics.goalpatch import edge_values, patch_domain
from srhc_pde.numerics.fieldsolve import make_grid

PATCH = GoalPatch(1.0)  # on a 2 mm field: the tests' small grids


@pytest.fixture(scope="module")
def left_patched(domains, model):
    base = srhc_pde.solve_field(domains["left"], model, h=2.0, n_theta=32)
    return base, srhc_pde.add_goal_patch(base, model, PATCH)


@pytest.mark.parametrize("scheme", ["upwind", "aligned"])
def test_constant_boundary_data_give_a_constant_solution(domains, scheme):
    """With the same value c beyond the walls and on the goal every exit is worth c: p ≡ c, which
    checks both ways the wall data enter (wall nodes as targets, exits at crossing points)."""
    d = domains["left"]
    grid = make_grid(d, 4.0, 16)
    sysm = build_system(grid, classify_nodes(grid, d), 20.0, 0.25, goal_value=0.3, wall_value=0.3,
                        scheme=scheme, domain=d)
    assert np.allclose(spla.spsolve(sysm.A.tocsc(), sysm.b), 0.3, atol=1e-10)
    calls = []

    def wall(q):
        calls.append(len(q))
        return np.full(len(q), 0.3)

    sysm2 = build_system(grid, classify_nodes(grid, d), 20.0, 0.25, goal_value=0.3, wall_value=wall,
                         scheme=scheme, domain=d)
    assert calls and np.allclose(sysm2.b, sysm.b, atol=1e-12)


@pytest.mark.parametrize("sigma, margin, tol", [(0.25, 20.0, 2e-4), (1.0, 6.0, 0.02)])
def test_patch_reproduces_the_global_fine_solve(domains, sigma, margin, tol):
    """The patch (h = 1 mm in a 2 mm field) against the same scheme solved at 1 mm everywhere, at
    the common nodes more than 4 mm inside the patch's edge. With the default noise paths that
    leave the patch rarely come back (measured: 2e-5 off, and 1e-5 with no edge data); with σ = 1
    and a 6 mm margin they do, and the edge data carry it (7e-3 off; 0.13 with 0 on the edge),
    while the 2 mm field itself is 0.06–0.13 RMS off there."""
    d = domains["left"]
    model = srhc_pde.DubinsModel(sigma=sigma)
    spec = GoalPatch(1.0, margin)
    base = srhc_pde.solve_field(d, model, h=2.0, n_theta=32)
    p = srhc_pde.add_goal_patch(base, model, spec).patch
    fine = srhc_pde.solve_field(d, model, h=1.0, n_theta=32)
    pg, fg = p.grid, fine.grid
    fi, fj = np.rint(pg.x / fg.h - fg.i0).astype(int), np.rint(pg.y / fg.h - fg.j0).astype(int)
    assert np.allclose(fg.x[fi], pg.x) and np.allclose(fg.y[fj], pg.y)
    X, Y = np.meshgrid(pg.x, pg.y, indexing="ij")
    (cx, cy), r = d.goal.center, d.goal.radius
    inner = (p.labels == INTERIOR) & (fine.labels[np.ix_(fi, fj)] == INTERIOR)
    inner &= np.hypot(X - cx, Y - cy) < r + margin - 4.0
    assert inner.sum() > 200
    fine_g = fine.g[np.ix_(fi, fj)][inner]
    assert np.max(np.abs(p.g[inner] - fine_g)) < tol
    q = np.column_stack([np.repeat(X[inner], pg.n_theta), np.repeat(Y[inner], pg.n_theta),
                         np.tile(pg.theta, int(inner.sum()))])
    assert np.sqrt(np.mean((base.probability(q) - fine_g.ravel()) ** 2)) > 0.03
    assert 0.0 <= p.g.min() and p.g.max() <= 1.0
    assert p.stats["max_principle_violation"] <= 1e-7


def test_edge_values_are_the_fields_off_the_walls_and_0_on_them(domains, left_patched, rng):
    base, _ = left_patched
    d = domains["left"]
    (cx, cy), radius = d.goal.center, PATCH.radius(d)
    value = edge_values(base)
    th = rng.uniform(-np.pi, np.pi, 3)
    edge = np.array([[cx + radius, cy, th[0]], [cx, cy - radius, th[1]], [cx - radius * 0.6, cy + radius * 0.8, th[2]]])
    assert np.array_equal(value(edge), base.probability(edge)) and base.probability(edge).max() > 0.0
    # on D's walls the value is 0 whatever the field reads there (boundary points may count as
    # inside D): a stand-in field worth 0.7 everywhere
    class Flat:
        domain = d

        @staticmethod
        def probability(q):
            return np.full(len(q), 0.7)

    on_wall = np.column_stack([d.region.edges.mean(axis=1), np.zeros(len(d.region.edges))])
    assert np.all(edge_values(Flat)(on_wall) == 0.0) and np.all(edge_values(Flat)(edge) == 0.7)


def test_evaluation_reads_the_patch_only_where_it_covers(domains, left_patched, rng):
    base, patched = left_patched
    d = domains["left"]
    q = random_states(d, 3000, rng)
    use = covered(q[:, :2], patched.patch, PATCH, guard=2 * base.grid.h)
    assert 100 < use.sum() < len(q) - 100
    got = patched.probability(q)
    assert np.array_equal(got[~use], base.probability(q[~use]))
    assert np.array_equal(got[use], patched.patch.probability(q[use]))
    (cx, cy), radius = d.goal.center, PATCH.radius(d)
    far = np.hypot(q[:, 0] - cx, q[:, 1] - cy) > radius - 2 * base.grid.h
    assert not use[far].any() and use[np.hypot(q[:, 0] - cx, q[:, 1] - cy) < radius - 3 * base.grid.h].all()
    assert np.array_equal(patched.omega(q), base.omega(q))  # ω* (and the controller) stay the field's own
    assert np.isnan(patched.probability([[np.nan, 0.0, 0.0]])[0])


def test_mirror_symmetry_of_patched_fields(domains, model, rng):
    left, right = (srhc_pde.solve_field(domains[n], model, h=2.0, n_theta=32, tol=1e-10, goal_patch=PATCH)
                   for n in ("left", "right"))
    (cx, cy), r = domains["left"].goal.center, domains["left"].goal.radius
    q = random_states(domains["left"], 4000, rng)
    q = q[np.hypot(q[:, 0] - cx, q[:, 1] - cy) < r + PATCH.margin - 4.0]
    assert len(q) > 100
    assert np.max(np.abs(left.probability(q) - right.probability(q * [1, -1, -1]))) < 1e-8


def test_patched_field_files_round_trip_and_detect_damage(left_patched, tmp_path, rng, domains):
    _, patched = left_patched
    path = patched.save(tmp_path / "f.npz")
    back = srhc_pde.Field.load(path)
    assert back.patch is not None and back.goal_patch == PATCH
    q = random_states(domains["left"], 500, rng)
    assert np.array_equal(back.probability(q), patched.probability(q))
    assert back.patch.stats["unknowns"] == patched.patch.stats["unknowns"]
    # a damaged patch array is caught by the one checksum; a missing one by name
    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    for name, change in (("patch_g.npy", lambda b: b[:-8] + np.float64(0.5).tobytes()), ("patch_g.npy", None)):
        bad = tmp_path / f"bad_{change is None}.npz"
        with zipfile.ZipFile(bad, "w") as zf:
            for n, data in members.items():
                if n != name:
                    zf.writestr(n, data)
                elif change is not None:
                    zf.writestr(n, change(data))
        with pytest.raises(FieldFileError, match=str(bad.name) + ".*(checksum|patch)"):
            srhc_pde.Field.load(bad)


def test_bad_patches_are_refused_before_any_work(domains, model, left_patched):
    for bad in (dict(h=0.0), dict(h=-1.0), dict(h=float("nan")), dict(h=1.0, margin=float("inf")), dict(h="1")):
        with pytest.raises(ArgumentError, match="goal patch (h|margin)"):
            GoalPatch(**bad)
    with pytest.raises(ArgumentError, match="finer than the field: patch h = 2 mm, field h = 2 mm"):
        srhc_pde.solve_field(domains["left"], model, h=2.0, n_theta=32, goal_patch=GoalPatch(2.0))
    with pytest.raises(GridError, match="under two grid cells"):
        srhc_pde.solve_field(domains["left"], model, h=40.0, n_theta=8, goal_patch=GoalPatch(15.0))
    with pytest.raises(ArgumentError, match="goal_patch"):
        srhc_pde.solve_field(domains["left"], model, h=2.0, n_theta=32, method="montecarlo", goal_patch=PATCH)
    base, patched = left_patched
    with pytest.raises(ArgumentError, match="PDE fields of g"):
        srhc_pde.add_goal_patch(srhc_pde.Field(base.domain, base.grid, base.g, base.omega_nodes, base.labels,
                                               {}, method="montecarlo"), model, PATCH)
    with pytest.raises(ArgumentError, match="solved for the model"):
        srhc_pde.add_goal_patch(base, srhc_pde.DubinsModel(sigma=0.3), PATCH)
    with pytest.raises(ArgumentError, match="hit-probability"):
        srhc_pde.Field(base.domain, base.grid, base.g, base.omega_nodes, base.labels, {}, kind="closed_loop",
                       patch=patched.patch)


def test_patch_domain_is_the_goals_part_of_d_in_the_disc(domains):
    d = domains["left"]
    pd = patch_domain(d, PATCH)
    assert pd.goal == d.goal
    (cx, cy), radius = d.goal.center, PATCH.radius(d)
    assert np.hypot(*(pd.region.outer - [cx, cy]).T).max() <= radius + 1e-9
    rng = np.random.default_rng(1)
    pts = np.array([cx, cy]) + rng.uniform(-radius, radius, (5000, 2))
    inside = pd.contains(pts)
    assert np.all(d.contains(pts[inside]))  # P ⊂ D
    in_both = d.contains(pts) & (np.hypot(*(pts - [cx, cy]).T) < radius * np.cos(np.pi / SIDES))
    assert np.array_equal(inside[in_both], np.ones(in_both.sum(), bool))  # the goal's part is all of it here


def test_cli_solve_and_info_with_a_goal_patch(tmp_path, capsys):
    out = tmp_path / "f.npz"
    assert main(["solve", "left", "--h", "2", "--n-theta", "32", "--goal-patch-h", "1", "-o", str(out)]) == 0
    assert "goal patch: h = 1 mm" in capsys.readouterr().out
    assert srhc_pde.Field.load(out).patch.grid.h == 1.0
    assert main(["info", str(out)]) == 0
    assert "goal patch: h = 1 mm, n_theta = 32" in capsys.readouterr().out
    bad = tmp_path / "bad.npz"
    for args in (["--goal-patch-h", "0"], ["--goal-patch-h", "2"], ["--goal-patch-h", "1", "--goal-patch-margin", "-3"]):
        assert main(["solve", "left", "--h", "2", "--n-theta", "32", *args, "-o", str(bad)]) == 2
        err = capsys.readouterr().err
        assert "goal patch" in err and "Traceback" not in err
        assert not bad.exists()


def test_the_patch_solve_starts_from_the_field_and_reaches_the_same_solution(domains, model, monkeypatch):
    """The patch solve starts from the field's g (goalpatch.patch_start, bilinear at the patch's
    unknowns, against the grid's own interpolation) and, solved to 1e-12, lands where a solve from
    zero does; to the default stop it takes fewer steps."""
    from srhc_pde.numerics import fieldsolve
    from srhc_pde.numerics.goalpatch import patch_start

    d = domains["left"]
    base = srhc_pde.solve_field(d, model, h=2.0, n_theta=32)
    pd, pgrid = fieldsolve.goal_patch_grid(d, base.grid, PATCH)
    unknowns = pgrid.nodes_labelled(classify_nodes(pgrid, pd), INTERIOR)[::-1]  # any order
    start = patch_start(base, pgrid, unknowns)
    ref = np.clip(base.grid.interpolate(base.g, pgrid.node_states(unknowns)), 0.0, 1.0)
    assert np.abs(start - ref).max() < 1e-12
    between = dataclasses.replace(pgrid, n_theta=64)  # headings between g's: linear in θ
    few = between.nodes_labelled(classify_nodes(between, pd), INTERIOR)[::7]
    assert np.abs(patch_start(base, between, few)
                  - np.clip(base.grid.interpolate(base.g, between.node_states(few)), 0, 1)).max() < 1e-12
    warm = [srhc_pde.add_goal_patch(base, model, PATCH, tol=tol).patch for tol in (1e-12, 1e-8)]
    monkeypatch.setattr(fieldsolve, "patch_start", lambda *a: None)
    cold = [srhc_pde.add_goal_patch(base, model, PATCH, tol=tol).patch for tol in (1e-12, 1e-8)]
    assert np.abs(warm[0].g - cold[0].g).max() < 1e-8
    assert warm[1].stats["iterations"] < cold[1].stats["iterations"]  # (measured: 2 against 3)
