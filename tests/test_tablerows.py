"""Rows from per-heading tables in sweep order (numerics/tablerows.py): the assembled matrix,
row by row, and a solve with it is the assembled solve."""

import numpy as np
import pytest

import srhc_pde
from srhc_pde.core.errors import ArgumentError
from srhc_pde.core.feedback import node_commands
from srhc_pde.core.grid import INTERIOR, classify_nodes
from srhc_pde.core.patch import GoalPatch
from srhc_pde.numerics import assembly
from srhc_pde.numerics.assembly import Discretization
from srhc_pde.numerics.fieldsolve import make_grid
from srhc_pde.numerics.sweeps import AngularMultigrid, QuadrantSmoother


def _pair(domain, model, h, nt, scheme):
    grid = make_grid(domain, h, nt)
    labels = classify_nodes(grid, domain)
    args = (grid, labels, model.v, model.sigma)
    return (Discretization(*args, scheme=scheme, domain=domain),
            Discretization(*args, scheme=scheme, domain=domain, from_tables=False))


def _assert_same_system(fast, slow, nt):
    """fast's system at nt headings is slow's permuted to the sweep order, entry by entry."""
    got, want = fast.system(nt), slow.system(nt)
    perm = fast.natural(nt, np.arange(len(want.b)))  # flat order → position in the sweep order
    P = np.argsort(perm)
    assert not np.array_equal(P, np.arange(len(P)))  # really another order
    np.testing.assert_array_equal(got.unknowns, want.unknowns[P])
    np.testing.assert_array_equal(got.b, want.b[P])
    np.testing.assert_array_equal(got.node_values.dense(), want.node_values.dense())
    W = want.A[P][:, P].tocsr()
    W.sort_indices()
    G = got.A.copy()
    G.sort_indices()
    assert G.nnz == W.nnz
    np.testing.assert_array_equal(G.indptr, W.indptr)
    np.testing.assert_array_equal(G.indices, W.indices)
    np.testing.assert_allclose(G.data, W.data, rtol=1e-15, atol=0)
    return got, want, P


@pytest.mark.parametrize("name,h,nt", [("straight", 4.0, 16), ("left", 2.0, 32), ("right", 3.0, 8)])
@pytest.mark.parametrize("scheme", ["aligned", "upwind"])
def test_table_rows_are_the_assembled_matrix_entry_by_entry(domains, model, name, h, nt, scheme):
    fast, slow = _pair(domains[name], model, h, nt, scheme)
    got, want, P = _assert_same_system(fast, slow, nt)
    x = np.random.default_rng(1).random(len(P))
    np.testing.assert_array_equal(fast.layout(nt, fast.natural(nt, x)), x)
    # the smoother needs no reordered copy, and sweeps the rows in the same order: the same iterate
    sm, ref = QuadrantSmoother(got.A, fast.quadrant_ordering()), QuadrantSmoother(want.A, slow.quadrant_ordering())
    assert sm.Ap is got.A
    r = want.A @ x
    np.testing.assert_allclose(fast.natural(nt, sm.smooth(np.zeros(len(x)), r[P], times=2)),
                               ref.smooth(np.zeros(len(x)), r, times=2), rtol=1e-12, atol=1e-12)
    # and so does the V-cycle over both levels (coarse levels in float64: the same arithmetic)
    ml, ml_ref = (AngularMultigrid(got.A, nt, fast, coarsest=4, coarse_dtype=np.float64),
                  AngularMultigrid(want.A, nt, slow, coarsest=4, coarse_dtype=np.float64))
    np.testing.assert_allclose(fast.natural(nt, ml.apply(r[P])), ml_ref.apply(r), rtol=1e-10, atol=1e-12)
    # float32 coarse levels (the default) round the coarse correction only: float32's 6e-8 of its
    # size (that of the output), grown over the coarse sweeps, far below what one step leaves of
    # the residual (3–12 %)
    ml32 = AngularMultigrid(got.A, nt, fast, coarsest=4)
    assert {sm.A.dtype for _, sm in ml32.levels[1:]} == {np.dtype(np.float32)}
    y32, y64 = ml32.apply(r[P]), ml.apply(r[P])
    assert np.max(np.abs(y32 - y64)) <= 1e-6 * np.max(np.abs(y64))


@pytest.mark.parametrize("profile", ["octoroach", "octoroach_slow"])
@pytest.mark.parametrize("scheme", ["aligned", "upwind"])
def test_closed_loop_rows_come_from_one_table_per_command(domains, model, profile, scheme):
    d = domains["left"]
    field = srhc_pde.solve_field(d, model, h=3.0, n_theta=16, scheme=scheme)
    prof = srhc_pde.load_profile(profile)
    c = node_commands(field, prof).ravel()[field.grid.nodes_labelled(field.labels, INTERIOR)]
    assert len(np.unique(c)) > 2  # several commands in use, each its own table
    args = (field.grid, field.labels, prof.speeds[c], model.sigma)
    kw = dict(omega=prof.rates[c], scheme=scheme, domain=d, classes=c)
    fast, slow = Discretization(*args, **kw), Discretization(*args, **kw, from_tables=False)
    assert fast.from_tables
    for nt in (16, 8):  # the coarse level's commands are injected as the coefficients are
        _assert_same_system(fast, slow, nt)


def test_closed_loop_solve_is_the_assembled_solve(domains, model, monkeypatch):
    d = domains["right"]
    field = srhc_pde.solve_field(d, model, h=2.0, n_theta=32)
    prof = srhc_pde.load_profile("octoroach_slow")
    fast = srhc_pde.closed_loop_field(field, prof, model, tol=1e-12)
    monkeypatch.setattr(assembly, "build_table_system", lambda *a, **k: (None, None))
    slow = srhc_pde.closed_loop_field(field, prof, model, tol=1e-12)
    assert abs(fast.g - slow.g).max() <= 1e-8
    assert fast.stats["iterations"] == slow.stats["iterations"]


@pytest.mark.parametrize("patch", [None, GoalPatch(0.5, margin=6.0)])
def test_solve_is_the_assembled_solve(domains, model, monkeypatch, patch):
    d = domains["left"]
    fast = srhc_pde.solve_field(d, model, h=2.0, n_theta=32, tol=1e-12, goal_patch=patch)
    monkeypatch.setattr(assembly, "build_table_system", lambda *a, **k: (None, None))  # every row assembled
    slow = srhc_pde.solve_field(d, model, h=2.0, n_theta=32, tol=1e-12, goal_patch=patch)
    assert abs(fast.g - slow.g).max() <= 1e-8
    assert fast.stats["iterations"] == slow.stats["iterations"]
    assert fast.stats["nonzeros"] == slow.stats["nonzeros"]
    if patch is not None:
        assert abs(fast.patch.g - slow.patch.g).max() <= 1e-8


def test_only_piecewise_constant_coefficients_come_from_tables(domains, model):
    d = domains["straight"]
    grid = make_grid(d, 4.0, 16)
    labels = classify_nodes(grid, d)
    n = grid.nodes_labelled(labels, INTERIOR).size
    speed = np.where(np.arange(n) % 3 == 0, model.v, 0.5 * model.v)
    assert Discretization(grid, labels, model.v, model.sigma, omega=0.3, scheme="aligned", domain=d).from_tables
    assert not Discretization(grid, labels, speed, model.sigma, scheme="aligned", domain=d).from_tables
    with pytest.raises(ArgumentError, match="constant sigma"):
        Discretization(grid, labels, speed, model.sigma, scheme="aligned", domain=d, from_tables=True)
    with pytest.raises(ArgumentError, match="constant within each class"):  # classes that do not fit the speeds
        Discretization(grid, labels, speed, model.sigma, scheme="aligned", domain=d, classes=np.zeros(n, int)).system()
    fine = Discretization(grid, labels, speed, model.sigma, scheme="aligned", domain=d, classes=np.arange(n) % 3 > 0)
    slow = Discretization(grid, labels, speed, model.sigma, scheme="aligned", domain=d, from_tables=False)
    _assert_same_system(fine, slow, 16)


@pytest.mark.parametrize("classes", [False, True])
def test_the_matrix_is_the_same_written_in_small_blocks(domains, model, monkeypatch, classes):
    """table_matrix writes each quadrant group a few planar nodes at a time (7 a block here)."""
    import functools

    from srhc_pde.numerics import tablerows

    d = domains["left"]
    field = srhc_pde.solve_field(d, model, h=3.0, n_theta=16)
    prof = srhc_pde.load_profile("octoroach_slow")
    c = node_commands(field, prof).ravel()[field.grid.nodes_labelled(field.labels, INTERIOR)]
    args = (field.grid, field.labels, prof.speeds[c] if classes else model.v, model.sigma)
    kw = dict(omega=prof.rates[c], classes=c) if classes else {}
    whole = Discretization(*args, scheme="aligned", domain=d, **kw).system().A
    monkeypatch.setattr(tablerows, "table_matrix", functools.partial(tablerows.table_matrix, block=7 * 16))
    small = Discretization(*args, scheme="aligned", domain=d, **kw)
    _assert_same_system(small, Discretization(*args, scheme="aligned", domain=d, from_tables=False, **kw), 16)
    assert (small.system().A != whole).nnz == 0
