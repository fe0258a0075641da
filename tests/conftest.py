"""Shared fixtures: the canonical domains and a few coarse fields (solved once per session)."""

from pathlib import Path

import numpy as np
import pytest

import srhc_pde

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT / "meshes"


@pytest.fixture(scope="session", autouse=True)
def field_cache(tmp_path_factory):
    """Fields the tests solve through missions are cached in a temporary directory, never in ~/.cache."""
    mp = pytest.MonkeyPatch()
    path = tmp_path_factory.mktemp("field_cache")
    mp.setenv("SRHC_PDE_CACHE", str(path))
    yield path
    mp.undo()


@pytest.fixture(scope="session")
def model():
    return srhc_pde.DubinsModel(v=20.0, sigma=0.25)


@pytest.fixture(scope="session")
def domains():
    return {n: srhc_pde.load_domain(MESHES / f"{n}.toml") for n in ("straight", "left", "right")}


@pytest.fixture(scope="session")
def coarse_fields(domains, model):
    """Fields at h = 4 mm, nθ = 16 (small, quick), default scheme."""
    return {n: srhc_pde.solve_field(d, model, h=4.0, n_theta=16) for n, d in domains.items()}


@pytest.fixture(scope="session")
def medium_fields(domains, model):
    """Fields at h = 2 mm, nθ = 32."""
    return {n: srhc_pde.solve_field(d, model, h=2.0, n_theta=32) for n, d in domains.items()}


def random_states(domain, n, rng, margin=0.0):
    """``n`` states uniformly in D outside the goal, at least ``margin`` mm from the walls."""
    x0, y0, x1, y1 = domain.region.bounds
    out = []
    while len(out) < n:
        p = np.column_stack([rng.uniform(x0, x1, 4 * n), rng.uniform(y0, y1, 4 * n)])
        ok = domain.contains(p) & ~domain.goal.contains(p)
        if margin > 0:
            ok &= domain.region.distance_to_boundary(p) >= margin
        out.extend(p[ok].tolist())
    p = np.array(out[:n])
    return np.column_stack([p, rng.uniform(-np.pi, np.pi, n)])


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="module")
def profile():
    """The OctoRoACH's profile (the paper's Table 1)."""
    from srhc_pde.core.commands import load_profile

    return load_profile(MESHES / "profiles" / "octoroach.toml")
