"""The fast vectorized assembly against a slow, obviously correct one, and M-matrix structure."""

import math

import numpy as np
import pytest

from srhc_pde.grid import GOAL, INTERIOR, classify_nodes
from srhc_pde.operator import SCHEMES, build_system
from srhc_pde.pipeline import make_grid


def sg_rate(sigma, omega, dth, direction):
    """Scharfetter–Gummel rate towards θ ± Δθ, written out: D·P/(e^P − 1) with P = ∓ω/(Δθ·D)."""
    D = 0.5 * sigma**2 / dth**2
    P = -direction * omega / (dth * D)
    return D if P == 0 else D * P / math.expm1(P)


def slow_upwind(grid, labels, speed, sigma, omega, goal_value):
    """Loop over nodes; write each row Σ r_j (p_j − p_i) = 0 from the formulas."""
    nx, ny, nt = grid.shape
    unknowns = [(i, j, k) for i in range(nx) for j in range(ny) for k in range(nt) if labels[i, j] == INTERIOR]
    index = {node: n for n, node in enumerate(unknowns)}
    A = np.zeros((len(unknowns), len(unknowns)))
    b = np.zeros(len(unknowns))
    dth = 2 * math.pi / nt
    for row, (i, j, k) in enumerate(unknowns):
        th = 2 * math.pi * k / nt
        c, s = math.cos(th), math.sin(th)
        c = 0.0 if abs(c) < 1e-12 else c
        s = 0.0 if abs(s) < 1e-12 else s
        q = (grid.x[i], grid.y[j], th)
        v, sg, om = speed(q), sigma(q), omega(q)
        jumps = [
            ((i + (1 if c >= 0 else -1), j, k), v * abs(c) / grid.h),
            ((i, j + (1 if s >= 0 else -1), k), v * abs(s) / grid.h),
            ((i, j, (k + 1) % nt), sg_rate(sg, om, dth, +1)),
            ((i, j, (k - 1) % nt), sg_rate(sg, om, dth, -1)),
        ]
        for (a, bb, kk), rate in jumps:
            A[row, row] += rate
            if labels[a, bb] == INTERIOR:
                A[row, index[(a, bb, kk)]] -= rate
            elif labels[a, bb] == GOAL:
                b[row] += rate * goal_value((grid.x[a], grid.y[bb], 2 * math.pi * kk / nt))
    return A, b


def test_fast_assembly_matches_slow_reference(domains):
    d = domains["left"]
    grid = make_grid(d, h=10.0, n_theta=8)
    labels = classify_nodes(grid, d)

    def speed(q):
        return 20.0 + 0.01 * q[0]

    def sigma(q):
        return 0.25 + 0.05 * math.sin(q[2])

    def omega(q):
        return 0.3 * math.cos(q[2]) - 0.001 * q[1]

    def goal(q):
        return 0.5 + 0.4 * math.cos(q[2])

    A_ref, b_ref = slow_upwind(grid, labels, speed, sigma, omega, goal)
    vec = lambda f: (lambda Q: np.array([f(tuple(r)) for r in Q]))  # noqa: E731
    sysm = build_system(grid, labels, vec(speed), vec(sigma), vec(omega), goal_value=vec(goal), scheme="upwind")
    assert sysm.A.shape == A_ref.shape
    assert np.allclose(sysm.A.toarray(), A_ref, rtol=1e-13, atol=1e-13)
    assert np.allclose(sysm.b, b_ref, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_m_matrix_structure(domains, scheme):
    d = domains["straight"]
    grid = make_grid(d, h=5.0, n_theta=16)
    labels = classify_nodes(grid, d)
    sysm = build_system(grid, labels, 20.0, 0.25, omega=0.1, scheme=scheme)
    A = sysm.A.tocoo()
    off = A.row != A.col
    assert np.all(A.data[off] <= 0), "off-diagonals must be non-positive"
    assert np.all(A.diagonal() > 0)
    rowsum = np.asarray(sysm.A.sum(axis=1)).ravel()
    assert np.all(rowsum >= -1e-12), "rows must be diagonally dominant"
    # zero row sums before the Dirichlet elimination: the diagonal is the total jump rate, and
    # what a row loses to elimination is exactly its rate into Dirichlet nodes
    unknowns = sysm.unknowns
    st = SCHEMES[scheme](grid, labels, unknowns, speed=np.full(len(unknowns), 20.0),
                         sigma=np.full(len(unknowns), 0.25), omega=np.full(len(unknowns), 0.1))
    total = st.rates.sum(axis=1) + (st.exit_rates.sum(axis=1) if st.exit_rates is not None else 0)
    assert np.allclose(A.diagonal(), total, rtol=1e-14)
    node_labels = np.repeat(labels.ravel(), grid.n_theta)
    to_dirichlet = np.where(node_labels[st.targets] != INTERIOR, st.rates, 0).sum(axis=1)
    if st.exit_rates is not None:
        to_dirichlet = to_dirichlet + st.exit_rates.sum(axis=1)
    assert np.allclose(rowsum, to_dirichlet, atol=1e-12)
    assert (to_dirichlet == 0).sum() > 0.5 * len(unknowns)


def test_unknown_scheme_lists_valid(domains):
    d = domains["straight"]
    grid = make_grid(d, h=5.0, n_theta=16)
    with pytest.raises(ValueError, match="valid schemes: .*upwind"):
        build_system(grid, classify_nodes(grid, d), 20.0, 0.25, scheme="nope")


def test_unknown_ordering_theta_fastest(domains):
    d = domains["straight"]
    grid = make_grid(d, h=5.0, n_theta=16)
    sysm = build_system(grid, classify_nodes(grid, d), 20.0, 0.25)
    u = sysm.unknowns
    assert np.all(np.diff(u) > 0)
    # every planar interior node contributes a contiguous block of n_theta unknowns
    assert len(u) % grid.n_theta == 0
    assert np.all(u.reshape(-1, grid.n_theta) % grid.n_theta == np.arange(grid.n_theta))


def test_theta_rates_limits():
    from srhc_pde.operator import theta_rates

    up, down = theta_rates(0.25, 0.0, 0.1)
    assert up == pytest.approx(0.5 * 0.25**2 / 0.01) and down == pytest.approx(up)
    # small drift: central differencing, D ± ω/(2Δθ)
    up, down = theta_rates(0.25, 1e-3, 0.1)
    D = 0.5 * 0.25**2 / 0.01
    assert up == pytest.approx(D + 1e-3 / 0.2, rel=1e-6) and down == pytest.approx(D - 1e-3 / 0.2, rel=1e-6)
    # large drift: upwinding, rate ω/Δθ one way and (almost) nothing the other way
    up, down = theta_rates(0.01, 5.0, 0.1)
    assert up == pytest.approx(5.0 / 0.1, rel=1e-6) and 0 <= down < 1e-12
    assert np.all(np.array(theta_rates(0.25, np.linspace(-50, 50, 101), 0.2)) >= 0)
