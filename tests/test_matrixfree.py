"""The matrix-free operator (numerics/matrixfree.py) is the assembled matrix, row by row, and a
solve with it is the assembled solve."""

import numpy as np
import pytest

import srhc_pde
from srhc_pde.core.grid import INTERIOR, classify_nodes
from srhc_pde.core.patch import GoalPatch
from srhc_pde.numerics import matrixfree
from srhc_pde.numerics.assembly import Discretization
from srhc_pde.numerics.fieldsolve import make_grid
from srhc_pde.numerics.sweeps import AngularMultigrid, QuadrantSmoother

pytestmark = pytest.mark.skipif(not matrixfree.available(), reason="numba is not installed")


def _pair(domain, model, h, nt, scheme, **coef):
    grid = make_grid(domain, h, nt)
    labels = classify_nodes(grid, domain)
    args = (grid, labels, model.v, model.sigma)
    fast = Discretization(*args, scheme=scheme, domain=domain, **coef)
    slow = Discretization(*args, scheme=scheme, domain=domain, matrix_free=False, **coef)
    return grid, fast, slow


@pytest.mark.parametrize("name,h,nt", [("straight", 4.0, 16), ("left", 2.0, 32), ("right", 3.0, 8)])
@pytest.mark.parametrize("scheme", ["aligned", "upwind"])
def test_operator_is_the_assembled_matrix_entry_by_entry(domains, model, name, h, nt, scheme):
    grid, fast, slow = _pair(domains[name], model, h, nt, scheme)
    mf, ref = fast.system(), slow.system()
    A = mf.A
    assert isinstance(A, matrixfree.StencilOperator) and 0.2 < A.regular_fraction < 1.0
    P = A.perm
    np.testing.assert_array_equal(mf.unknowns, ref.unknowns[P])
    np.testing.assert_array_equal(mf.b, ref.b[P])
    np.testing.assert_array_equal(mf.node_values, ref.node_values)
    want = ref.A[P][:, P].tocsr()
    got = A.tocsr()
    assert got.nnz == want.nnz == A.nnz
    # the diagonal of a regular row is stored as its inverse: equal to round-off
    assert abs(got - want).max() <= 1e-14 * abs(want).max()
    x = np.random.default_rng(1).random(A.shape[0])
    np.testing.assert_allclose(A @ x, want @ x, rtol=1e-13, atol=1e-13 * abs(want).max())
    np.testing.assert_array_equal(A.natural(A.layout(x)), x)
    # the smoother visits the rows in QuadrantSmoother's order: the same iterate
    sm = matrixfree.StencilSmoother(A, grid)
    qs = QuadrantSmoother(ref.A, slow.quadrant_ordering())
    x_ref = qs.smooth(np.zeros(len(x)), ref.A @ x, times=2)
    x_mf = sm.smooth(np.zeros(len(x)), A.layout(ref.A @ x), times=2)
    np.testing.assert_allclose(A.natural(x_mf), x_ref, rtol=1e-12, atol=1e-12)
    # and the V-cycle (both levels) too
    r = np.random.default_rng(2).random(len(x))
    ml_ref, ml_mf = AngularMultigrid(ref.A, nt, slow, coarsest=4), AngularMultigrid(A, nt, fast, coarsest=4)
    np.testing.assert_allclose(A.natural(ml_mf.apply(A.layout(r))), ml_ref.apply(r), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("patch", [None, GoalPatch(0.5, margin=6.0)])
def test_solve_is_the_assembled_solve(domains, model, monkeypatch, patch):
    d = domains["left"]
    fast = srhc_pde.solve_field(d, model, h=2.0, n_theta=32, tol=1e-12, goal_patch=patch)
    monkeypatch.setenv("SRHC_PDE_MATRIX_FREE", "0")
    assert not matrixfree.available()
    slow = srhc_pde.solve_field(d, model, h=2.0, n_theta=32, tol=1e-12, goal_patch=patch)
    assert abs(fast.g - slow.g).max() <= 1e-8
    assert fast.stats["iterations"] == slow.stats["iterations"]
    assert fast.stats["nonzeros"] == slow.stats["nonzeros"]
    if patch is not None:
        assert abs(fast.patch.g - slow.patch.g).max() <= 1e-8


def test_non_constant_coefficients_are_assembled(domains, model):
    grid = make_grid(domains["straight"], 4.0, 16)
    labels = classify_nodes(grid, domains["straight"])
    n = grid.nodes_labelled(labels, INTERIOR).size
    turning = Discretization(grid, labels, model.v, model.sigma, omega=0.3, scheme="aligned", domain=domains["straight"])
    assert not turning.matrix_free
    with pytest.raises(ValueError, match="constant speed"):
        Discretization(grid, labels, np.full(n, model.v), model.sigma, scheme="aligned", domain=domains["straight"],
                       matrix_free=True)
