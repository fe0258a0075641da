import numpy as np
import pytest

import srhc_pde
from conftest import MESHES
from srhc_pde.core.errors import SolverError
from srhc_pde.core.grid import classify_nodes
from srhc_pde.numerics.assembly import build_system
from srhc_pde.numerics.fieldsolve import make_grid
from srhc_pde.numerics.solvers import SOLVERS, make_solver


@pytest.fixture(scope="module")
def system(domains):
    d = domains["left"]
    grid = make_grid(d, h=5.0, n_theta=16)
    return build_system(grid, classify_nodes(grid, d), 20.0, 0.25)


@pytest.mark.parametrize("name", ["sweep", "rs", "air", "sa"])
def test_amg_matches_direct(system, name):
    x_ref, st_ref = make_solver("direct")(system.A, system.b)
    x, st = make_solver(name, tol=1e-11, maxiter=2000)(system.A, system.b)
    assert st["residual"] <= 1e-11
    assert np.max(np.abs(x - x_ref)) < 1e-8
    assert st["method"] == name and st["iterations"] >= 1


def test_auto_picks_direct_only_for_small(system):
    n = system.A.shape[0]
    assert n > 2_000 and make_solver("auto").resolved_name(n) == "sweep"
    assert make_solver("auto").resolved_name(n, family=object()) == "angular"
    assert make_solver("auto", direct_limit=n).resolved_name(n) == "direct"


def test_reuse_preconditioner_for_new_rhs(system):
    s = make_solver("rs")
    ml = s.setup(system.A)
    x1, st1 = s(system.A, system.b, preconditioner=ml)
    x2, st2 = s(system.A, 0.5 * system.b, preconditioner=ml)
    assert st1["setup_s"] == st2["setup_s"] == 0.0
    assert np.allclose(x2, 0.5 * x1, atol=1e-9)


def test_settings_are_immutable_and_krylov_reports_real_residuals(system):
    import dataclasses

    s = make_solver("sweep", tol=1e-11, maxiter=2000)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.tol = 1e-3
    x, st = s(system.A, system.b)
    r = np.array(st["krylov_residuals"])
    assert st["krylov_info"] == 0 and len(r) == st["iterations"] and np.all(r > 0)
    assert r[-1] < 1e-6 * r[0] and r.min() == r[-1]  # GMRES's residual norms fall (minimal residual)


def test_unmet_tolerance_is_an_error(system):
    with pytest.raises(SolverError, match="true relative residual"):
        make_solver("rs", tol=1e-14, maxiter=2)(system.A, system.b)


def test_bad_solver_names_and_options():
    with pytest.raises(ValueError, match="valid solvers: " + ", ".join(SOLVERS)):
        make_solver("cg")
    with pytest.raises(ValueError, match="bad solver option"):
        make_solver("rs", bogus=1)
    with pytest.raises(ValueError, match="tol must be in"):
        make_solver("rs", tol=0)


def test_solve_field_rejects_bad_inputs(domains, model):
    with pytest.raises(ValueError, match="valid schemes"):
        srhc_pde.solve_field(domains["straight"], model, h=4, n_theta=16, scheme="magic")
    with pytest.raises(srhc_pde.GridError, match="n_theta"):
        srhc_pde.solve_field(domains["straight"], model, h=4, n_theta=2)
    with pytest.raises(srhc_pde.GridError, match="h must be"):
        srhc_pde.solve_field(domains["straight"], model, h=-1, n_theta=16)
    with pytest.raises(srhc_pde.ModelError, match="sigma"):
        srhc_pde.DubinsModel(20.0, 0.0)
    with pytest.raises(srhc_pde.ModelError, match="speed"):
        srhc_pde.DubinsModel(float("nan"), 0.25)


def test_maximum_principle_violation_is_a_solver_failure(domains, model, monkeypatch):
    import srhc_pde.numerics.fieldsolve as pipeline

    real = pipeline.make_solver

    def skewed(*args, **kwargs):
        inner = real(*args, **kwargs)

        def solve(A, b, **kw):
            x, stats = inner(A, b, **kw)
            return x - 1e-3, stats

        solve.resolved_name = inner.resolved_name
        return solve

    monkeypatch.setattr(pipeline, "make_solver", skewed)
    with pytest.raises(SolverError, match="maximum principle"):
        srhc_pde.solve_field(domains["straight"], model, h=5, n_theta=16)


def test_default_stop_leaves_algebraic_error_far_below_the_schemes(domains, model):
    """The default tolerance (a true relative residual of 1e-8) against a solve to 1e-12: g within
    1e-5 everywhere (issue 16 asks ≤ 1e-4; the scheme's own error is ~1e-2), and the quantized ω*
    command unchanged wherever g > 1e-3 (validation/tolerance_check.py measures the default grid)."""
    from srhc_pde.core.commands import load_profile
    from srhc_pde.core.grid import INTERIOR

    d = domains["left"]
    default = srhc_pde.solve_field(d, model, h=2.0, n_theta=32)
    tight = srhc_pde.solve_field(d, model, h=2.0, n_theta=32, tol=1e-12)
    assert default.stats["residual"] > 1e-12  # the default really stops earlier
    assert np.max(np.abs(default.g - tight.g)) <= 1e-5
    quantize = load_profile("octoroach").quantize
    interior = (default.labels == INTERIOR)[..., None] & (tight.g > 1e-3)
    assert np.array_equal(quantize(default.omega_nodes[interior]), quantize(tight.omega_nodes[interior]))



@pytest.mark.parametrize("rate, stationary", [(0.5, True), (0.8, False)])
def test_stationary_iteration_goes_on_while_steps_contract_enough(rate, stationary):
    # damped Jacobi on a diagonal system: every stationary step cuts the residual by exactly `rate`
    import scipy.sparse as sp

    from srhc_pde.numerics.sweeps import KrylovPreconditioner

    n = 50
    A = sp.diags(np.linspace(1.0, 2.0, n)).tocsr()

    class Damped(KrylovPreconditioner):
        def apply(self, r):
            return (1 - rate) * r / A.diagonal()

    ml = Damped()
    ml.A = A
    b, res = np.ones(n), []
    x, info = ml.solve(b, np.zeros(n), 1e-8, 400, res)
    assert info == 0 and np.linalg.norm(b - A @ x) <= 1e-8 * np.linalg.norm(b)
    steps = np.array(res[1:]) / np.array(res[:-1])
    if stationary:  # rate < contraction: no GMRES, every step the stationary one
        assert rate < KrylovPreconditioner.contraction
        np.testing.assert_allclose(steps, rate, rtol=1e-6)
        assert len(res) - 1 == int(np.ceil(np.log(1e-8) / np.log(rate)))
    else:  # GMRES takes over at once and solves a diagonal system in far fewer steps
        assert rate > KrylovPreconditioner.contraction
        assert len(res) - 1 < np.log(1e-8) / np.log(rate) / 2


def test_slow_steps_deepen_the_angular_hierarchy(model, monkeypatch):
    """A plain field on a 1.6 × 1.2 m room at 10 mm / 32 headings: the sweeps alone contract too
    little, so the hierarchy gains coarser heading levels (16, 8) and converges in a few
    stationary steps, to the solution GMRES finds without them."""
    from srhc_pde.core.domain import Domain, GoalDisc
    from srhc_pde.core.geometry import Region
    from srhc_pde.numerics.sweeps import AngularMultigrid

    room = Domain("room", Region(np.array([[0.0, 0.0], [1600.0, 0.0], [1600.0, 1200.0], [0.0, 1200.0]])),
                  GoalDisc((1450.0, 1050.0), 40.0))
    deep = srhc_pde.solve_field(room, model, h=10.0, n_theta=32, tol=1e-10)
    assert deep.stats["levels"] >= 2 and deep.stats["iterations"] <= 16, deep.stats
    monkeypatch.setattr(AngularMultigrid, "deepen", lambda self: False)
    flat = srhc_pde.solve_field(room, model, h=10.0, n_theta=32, tol=1e-10)
    assert flat.stats["levels"] == 1 and flat.stats["iterations"] > 2 * deep.stats["iterations"], flat.stats
    assert np.max(np.abs(deep.g - flat.g)) < 1e-7


@pytest.mark.parametrize("name", ["left", "right"])
def test_float32_coarse_levels_give_the_float64_solution(domains, model, name):
    """The angular multigrid's coarse levels in float32 (the default) against float64: the same
    steps to a 1e-12 stop, solutions 1e-10 apart (the stop's own reach), and the coarse matrices
    are the float64 ones rounded."""
    from srhc_pde.numerics.assembly import Discretization
    from srhc_pde.numerics.sweeps import AngularMultigrid

    d = domains[name]
    grid = make_grid(d, h=2.0, n_theta=32)
    fam = Discretization(grid, classify_nodes(grid, d), model.v, model.sigma, scheme="aligned", domain=d)
    A, b = fam.system().A, fam.system().b
    slv = make_solver("angular", tol=1e-12)
    runs = {dt: slv(A, b, family=fam, preconditioner=AngularMultigrid(A, 32, fam, coarsest=16, coarse_dtype=dt))
            for dt in (np.float32, np.float64)}
    (p32, s32), (p64, s64) = runs[np.float32], runs[np.float64]
    assert s32["iterations"] == s64["iterations"] and s32["levels"] == 2
    assert np.max(np.abs(p32 - p64)) <= 1e-10
    coarse = fam.operator(16, np.float32)
    np.testing.assert_array_equal(coarse.data, fam.operator(16, np.float64).data.astype(np.float32))


def test_residual_norm_without_blas_matches_numpy():
    from srhc_pde.numerics.sweeps import norm

    rng = np.random.default_rng(3)
    for v in (rng.standard_normal(1_000_003), rng.random(7) * 1e-150, np.zeros(5), np.array([3.0, -4.0]),
              np.array([3, 4]), np.full(4, 2**40)):
        assert norm(v) == pytest.approx(float(np.linalg.norm(v)), rel=1e-13, abs=0.0)


def test_the_angular_solver_takes_pyamgs_kernel_without_importing_pyamg(tmp_path):
    """In a fresh process a field solve loads only pyamg's relaxation extension, and a later
    ``import pyamg`` takes that same module: its AMG solvers still work, and the kernel does what
    pyamg's does (one forward pass on a small system, against scipy's triangular solve)."""
    import subprocess
    import sys

    script = tmp_path / "fresh.py"
    script.write_text(
        "import sys\nimport numpy as np\nimport scipy.sparse as sp\nimport scipy.sparse.linalg as spla\n"
        "import srhc_pde\nfrom srhc_pde.numerics.sweeps import gauss_seidel\n"
        "d = srhc_pde.load_domain(sys.argv[1])\n"
        "f = srhc_pde.solve_field(d, srhc_pde.DubinsModel(), h=4.0, n_theta=16, solver='angular')\n"
        "assert 'pyamg' not in sys.modules and 'pyamg.amg_core.relaxation' in sys.modules\n"
        "rng = np.random.default_rng(0)\n"
        "A = sp.random(40, 40, density=0.2, random_state=1, format='csr') + sp.identity(40, format='csr') * 10\n"
        "A = A.tocsr(); b = rng.normal(size=40); x = np.zeros(40)\n"
        "gauss_seidel()(A.indptr, A.indices, A.data, x, b, 0, 40, 1)\n"
        "want = spla.spsolve_triangular(sp.tril(A).tocsr(), b, lower=True)\n"
        "assert np.allclose(x, want, rtol=1e-12, atol=1e-12)\n"
        "import pyamg\n"
        "assert pyamg.amg_core.relaxation is sys.modules['pyamg.amg_core.relaxation']\n"
        "g = srhc_pde.solve_field(d, srhc_pde.DubinsModel(), h=4.0, n_theta=16, solver='rs')\n"
        "assert np.abs(g.g - f.g).max() < 1e-6\n"
        "print('ok')\n")
    out = subprocess.run([sys.executable, str(script), str(MESHES / "straight.toml")], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_the_kernel_falls_back_to_importing_pyamg(monkeypatch):
    """Where pyamg's files are not where the direct load looks, the kernel comes from ``import pyamg``."""
    import importlib.util
    import sys

    from pyamg import amg_core

    from srhc_pde.numerics import sweeps

    monkeypatch.delitem(sys.modules, "pyamg.amg_core.relaxation")
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)  # no such package, as far as it knows
    sweeps.gauss_seidel.cache_clear()
    try:
        assert sweeps.gauss_seidel() is amg_core.gauss_seidel
    finally:
        sweeps.gauss_seidel.cache_clear()


def _threads(_job):
    from srhc_pde.parallel import solve_threads

    return solve_threads()


def test_a_solve_takes_a_second_thread_only_where_the_process_has_the_cores(monkeypatch):
    """solve_threads: the environment variable when set (a bad value is an error naming it), else
    the CPUs the process may use; the package's process pools give each worker one thread, so a
    closed loop there assembles its coarse levels in turn (Solver.assemble_ahead)."""
    from srhc_pde.core.errors import ArgumentError
    from srhc_pde.parallel import THREADS_ENV, run_tasks, solve_threads

    monkeypatch.setenv(THREADS_ENV, "3")
    assert solve_threads() == 3
    monkeypatch.setenv(THREADS_ENV, "many")
    with pytest.raises(ArgumentError, match=f"{THREADS_ENV}='many'"):
        solve_threads()
    monkeypatch.delenv(THREADS_ENV)
    assert solve_threads() == len(__import__("os").sched_getaffinity(0))
    assert list(run_tasks(_threads, [0, 1], workers=2)) == [1, 1]
    assert THREADS_ENV not in __import__("os").environ  # (the pool's workers only)
