"""The Feynman–Kac Monte Carlo module: known answers, interval coverage, workers, bad inputs."""

import numpy as np
import pytest

import srhc_pde
from srhc_pde.core.grid import GOAL
from srhc_pde.montecarlo.fieldestimate import hit_probability_mc
from srhc_pde.montecarlo.paths import ClearanceMap
from srhc_pde.montecarlo.statistics import wilson_interval

TINY_NOISE = srhc_pde.DubinsModel(v=20.0, sigma=1e-6)


def test_deterministic_straight_paths(domains):
    """σ → 0: a path aimed through the goal hits it, one aimed past it (or backwards) misses."""
    d = domains["straight"]
    q = np.array([[0.0, 0.0, 0.0], [0.0, 25.0, 0.0], [0.0, 0.0, np.pi], [0.0, 15.0, 0.0]])
    r = hit_probability_mc(d, TINY_NOISE, q, 200, seed=1)
    assert r.p.tolist() == [1.0, 0.0, 0.0, 1.0]
    assert np.all(r.undecided == 0)


def test_exit_at_once_through_the_wall(domains, model):
    """Heading straight out of a wall 0.05 mm away: the first step crosses it (segment test,
    not an end-point test: the end point of a 0.2 mm step is outside, but so would be a path
    that grazes a corner)."""
    d = domains["straight"]
    r = hit_probability_mc(d, model, np.array([[100.0, 49.95, np.pi / 2]]), 1000, seed=2)
    assert r.p[0] == 0.0
    assert r.steps == 1000  # every path ended in its first step


def test_corner_crossing_is_detected():
    """A step that cuts the corner of a non-convex domain between two samples counts as an exit."""
    d = srhc_pde.Domain("l", srhc_pde.Region(np.array([[0, 0], [10, 0], [10, 5], [5, 5], [5, 10], [0, 10]], float)),
                        srhc_pde.GoalDisc((2.0, 8.0), 1.5))
    m = srhc_pde.DubinsModel(v=100.0, sigma=1e-6)
    # from (4, 6) heading to (6, 4) through the reflex corner at (5, 5): start and end are inside
    r = hit_probability_mc(d, m, np.array([[4.0, 5.9, -np.pi / 4 + 0.01]]), 50, dt=0.03, seed=3)
    assert r.p[0] == 0.0


def test_wilson_interval_coverage():
    """Over 2000 binomial experiments with known p the 95 % Wilson interval covers p 93–97 % of the time."""
    rng = np.random.default_rng(2026)
    for p, n in ((0.5, 100), (0.1, 200), (0.02, 500)):
        k = rng.binomial(n, p, size=2000)
        low, high = wilson_interval(k, n)
        cover = np.mean((low <= p) & (p <= high))
        assert 0.93 <= cover <= 0.97, (p, n, cover)


def test_monte_carlo_agrees_with_the_pde_far_from_walls_and_goal(domains, model):
    """The estimator against an independent code: the default-resolution PDE solution (max error
    0.012 at the reference's states >= 5 mm from walls, README) at four states far from the walls
    and the goal, each within 0.012 + the 99 % half-width of 20 000 paths (measured: |MC - PDE| <=
    0.004 at these states). A biased exit test (a missed corner, a late goal) moves these by more."""
    d = domains["straight"]
    q = np.array([[100.0, 0.0, 0.0], [60.0, 20.0, 0.3], [20.0, 0.0, -0.2], [120.0, -10.0, 0.2]])
    pde = srhc_pde.solve_field(d, model, h=1.0, n_theta=64).probability(q)
    mc = hit_probability_mc(d, model, q, 20000, seed=7, workers=2)
    half99 = 2.576 * np.sqrt(mc.p * (1 - mc.p) / 20000)
    assert np.all(np.abs(mc.p - pde) <= 0.012 + half99), (mc.p, pde)
    assert np.all((0.05 < pde) & (pde < 0.95))  # states where g is neither 0 nor 1: the check has teeth


def test_results_independent_of_workers(domains, model):
    d = domains["left"]
    q = np.array([[0.0, 0.0, 0.0], [100.0, 60.0, 1.4], [30.0, -20.0, 0.2]])
    a = hit_probability_mc(d, model, q, 700, seed=5, workers=1)
    b = hit_probability_mc(d, model, q, 700, seed=5, workers=2)
    assert np.array_equal(a.hits, b.hits) and a.steps == b.steps
    c = hit_probability_mc(d, model, q, 700, seed=6, workers=1)
    assert not np.array_equal(a.hits, c.hits)


def test_undecided_paths_are_reported(domains, model):
    r = hit_probability_mc(domains["straight"], model, np.array([[0.0, 0.0, 0.0]]), 300, t_max=1.0, seed=1)
    assert r.undecided[0] > 250 and r.hits[0] == 0


@pytest.mark.parametrize(
    "kwargs,needle",
    [({"n_paths": 0}, "n_paths must be"), ({"dt": 0.0}, "dt must be"), ({"dt": -1.0}, "dt must be"),
     ({"q": [[500.0, 0.0, 0.0]]}, "outside domain"), ({"q": [[np.nan, 0.0, 0.0]]}, "not finite"),
     ({"q": [[0.0, 0.0]]}, r"\(m, 3\)")],
)
def test_bad_inputs(domains, model, kwargs, needle):
    args = {"q": [[0.0, 0.0, 0.0]], "n_paths": 10, "dt": 0.01} | kwargs
    with pytest.raises(ValueError, match=needle):
        hit_probability_mc(domains["straight"], model, np.array(args.pop("q")), **args)


def test_clearance_map_is_a_lower_bound(domains, rng):
    d = domains["left"]
    cm = ClearanceMap(d.region, cell=2.0)
    x0, y0, x1, y1 = d.region.bounds
    p = np.column_stack([rng.uniform(x0 - 5, x1 + 5, 5000), rng.uniform(y0 - 5, y1 + 5, 5000)])
    inside = d.contains(p)
    exact = d.region.distance_to_boundary(p)
    assert np.all(cm(p)[inside] <= exact[inside] + 1e-12)
    assert np.all(cm(p)[~inside] <= exact[~inside] + 1e-12)


def test_montecarlo_field_method(domains, model):
    d = domains["straight"]
    msgs = []
    f = srhc_pde.solve_field(d, model, h=10.0, n_theta=4, method="montecarlo", n_paths=40, progress=msgs.append)
    assert f.method == "montecarlo" and f.stats["n_paths"] == 40
    assert "projected" in msgs[0]
    assert f.g.min() >= 0 and f.g.max() <= 1 and np.all(f.g[f.labels == GOAL] == 1)
    with pytest.raises(ValueError, match="valid methods"):
        srhc_pde.solve_field(d, model, method="magic")


def test_dask_local_cluster_gives_the_same_result(domains, model):
    distributed = pytest.importorskip("distributed")
    d = domains["straight"]
    q = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.1]])
    local = hit_probability_mc(d, model, q, 600, seed=8)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  host="127.0.0.1") as cluster:
        remote = hit_probability_mc(d, model, q, 600, seed=8, scheduler=cluster.scheduler_address)
        with distributed.Client(cluster) as client:
            again = hit_probability_mc(d, model, q, 600, seed=8, scheduler=client)
    assert np.array_equal(local.hits, remote.hits) and np.array_equal(local.hits, again.hits)


def test_scheduler_without_the_extra_is_a_clear_error(domains, model, monkeypatch):
    import builtins

    real = builtins.__import__

    def fake(name, *a, **k):
        if name == "distributed":
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(ValueError, match="cluster' extra"):
        hit_probability_mc(domains["straight"], model, np.array([[0.0, 0.0, 0.0]]), 10, scheduler="tcp://127.0.0.1:1")
