"""The fast vectorized assembly against a slow, obviously correct one, and M-matrix structure."""

import math

import numpy as np
import pytest

from srhc_pde.core.grid import GOAL, INTERIOR, classify_nodes
from srhc_pde.numerics.assembly import SCHEMES, build_system
from srhc_pde.numerics.fieldsolve import make_grid


def sg_rate(sigma, omega, dth, direction):
    """Scharfetter–Gummel rate towards θ ± Δθ, written out: D·P/(e^P − 1) with P = ∓ω/(Δθ·D)."""
    D = 0.5 * sigma**2 / dth**2
    P = -direction * omega / (dth * D)
    return D if P == 0 else D * P / math.expm1(P)


def dense_system(grid, labels, jumps_of, goal_value=lambda q: 1.0):
    """Loop over the interior nodes; write each row Σ r_j (p_j − p_i) = 0 from ``jumps_of(i, j, k)``,
    which returns ``(jumps, exit_rate, exit_value)`` with jumps ``[((i, j, k), rate), ...]``."""
    nx, ny, nt = grid.shape
    unknowns = [(i, j, k) for i in range(nx) for j in range(ny) for k in range(nt) if labels[i, j] == INTERIOR]
    index = {node: n for n, node in enumerate(unknowns)}
    A = np.zeros((len(unknowns), len(unknowns)))
    b = np.zeros(len(unknowns))
    for row, (i, j, k) in enumerate(unknowns):
        jumps, exit_rate, exit_val = jumps_of(i, j, k)
        A[row, row] += exit_rate
        b[row] += exit_rate * exit_val
        for (a, bb, kk), rate in jumps:
            A[row, row] += rate
            if labels[a, bb] == INTERIOR:
                A[row, index[(a, bb, kk)]] -= rate
            elif labels[a, bb] == GOAL:
                b[row] += rate * goal_value((grid.x[a], grid.y[bb], 2 * math.pi * kk / nt))
    return A, b


def _trig(k, nt):
    th = 2 * math.pi * k / nt
    c, s = math.cos(th), math.sin(th)
    return th, (0.0 if abs(c) < 1e-12 else c), (0.0 if abs(s) < 1e-12 else s)


def slow_upwind(grid, labels, speed, sigma, omega, goal_value):
    """The axis-split upwind rates, written out node by node."""
    nt = grid.n_theta
    dth = 2 * math.pi / nt

    def jumps_of(i, j, k):
        th, c, s = _trig(k, nt)
        q = (grid.x[i], grid.y[j], th)
        v, sg, om = speed(q), sigma(q), omega(q)
        return [((i + (1 if c >= 0 else -1), j, k), v * abs(c) / grid.h),
                ((i, j + (1 if s >= 0 else -1), k), v * abs(s) / grid.h),
                ((i, j, (k + 1) % nt), sg_rate(sg, om, dth, +1)),
                ((i, j, (k - 1) % nt), sg_rate(sg, om, dth, -1))], 0.0, 0.0

    return dense_system(grid, labels, jumps_of, goal_value)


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
    sysm = build_system(grid, labels, 20.0, 0.25, omega=0.1, scheme=scheme, domain=d)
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
                         sigma=np.full(len(unknowns), 0.25), omega=np.full(len(unknowns), 0.1), domain=d)
    total = st.rates.sum(axis=1) + (st.exit_rates.sum(axis=1) if st.exit_rates is not None else 0)
    assert np.allclose(A.diagonal(), total, rtol=1e-14)
    node_labels = np.repeat(labels.ravel(), grid.n_theta)
    to_dirichlet = np.where(node_labels[st.targets] != INTERIOR, st.rates, 0).sum(axis=1)
    assert np.all(st.rates >= 0) and (st.exit_rates is None or np.all(st.exit_rates >= 0))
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
    from srhc_pde.numerics.stencil import theta_rates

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


def _ray_event(p, q, domain):
    """First event on segment p→q, written out: (t, 'wall' | 'goal') or (inf, None)."""
    best, kind = math.inf, None
    for a, b in domain.region.edges.tolist():
        d = (q[0] - p[0], q[1] - p[1])
        e = (b[0] - a[0], b[1] - a[1])
        den = d[0] * e[1] - d[1] * e[0]
        if den == 0:
            continue
        w = (a[0] - p[0], a[1] - p[1])
        t = (w[0] * e[1] - w[1] * e[0]) / den
        u = (w[0] * d[1] - w[1] * d[0]) / den
        if 0 <= t <= 1 and 0 <= u <= 1 and t < best:
            best, kind = t, "wall"
    cx, cy = domain.goal.center
    r = domain.goal.radius
    d = (q[0] - p[0], q[1] - p[1])
    f = (p[0] - cx, p[1] - cy)
    A2 = d[0] ** 2 + d[1] ** 2
    B = 2 * (f[0] * d[0] + f[1] * d[1])
    C = f[0] ** 2 + f[1] ** 2 - r * r
    disc = B * B - 4 * A2 * C
    tol = 1e-9 * r * r  # on the circle: enters at once only heading in; touching is not entering
    if C < -tol or (abs(C) <= tol and B < 0):
        tg = 0.0
    elif C > tol and disc > 4 * A2 * tol and A2 > 0:
        tg = (-B - math.sqrt(disc)) / (2 * A2)
        tg = tg if 0 <= tg <= 1 else math.inf
    else:
        tg = math.inf
    if tg <= best:
        best, kind = tg, "goal"
    return best, kind


def _slow_arc(th, omega, speed, cells, h):
    """The arc ending on the ``cells``-th line: (φ, chord δ, time τ, turn), by the same fixed point."""
    def big(a):
        return max(abs(math.cos(a)), abs(math.sin(a)))

    def sinc(a):
        return 1.0 if a == 0 else math.sin(a) / a

    tau = cells * h / (speed * big(th))
    for _ in range(6 if omega != 0 else 0):
        tau = cells * h / (big(th + 0.5 * omega * tau) * speed * sinc(0.5 * omega * tau))
    half = 0.5 * omega * tau
    delta = cells * h / big(th + half)
    return th + half, delta, delta / (speed * sinc(half)), 2 * half


def _slow_transport(grid, labels, domain, i, j, k, cells, speed, omega):
    """One node's arc jump landing ``cells`` lines ahead, at the two headings bracketing the landing
    heading; retried nearer when the upstream bracket is beyond a boundary, or the downstream one in
    the goal while the heading points out of the disc where the landing line enters it (at one line:
    all weight on the interior bracket)."""
    h, nt = grid.h, grid.n_theta
    th0 = 2 * math.pi * k / nt
    th, delta, tau, turn = _slow_arc(th0, omega, speed, cells, h)
    c, s = math.cos(th), math.sin(th)
    c, s = (0.0 if abs(c) < 1e-12 else c), (0.0 if abs(s) < 1e-12 else s)
    x, y = grid.x[i], grid.y[j]
    sx, sy = (1 if c >= 0 else -1), (1 if s >= 0 else -1)
    if abs(c) >= abs(s):
        off = cells * abs(s) / abs(c)
        w = math.floor(off + 1e-12)
        na, nb = (i + cells * sx, j + w * sy), (i + cells * sx, j + (w + 1) * sy)
    else:
        off = cells * abs(c) / abs(s)
        w = math.floor(off + 1e-12)
        na, nb = (i + w * sx, j + cells * sy), (i + (w + 1) * sx, j + cells * sy)
    t = min(max(off - w, 0.0), 1.0)
    if t == 0:
        nb = na  # lands on a node: the second bracket node is not used
    shift = turn / (2 * math.pi / nt)
    a = math.floor(shift + 1e-12)
    f = min(max(shift - a, 0.0), 1.0)
    ks = ((k + a) % nt, (k + a + 1) % nt)
    rate = 1.0 / tau
    land = (x + delta * c, y + delta * s)
    t_ev, kind = _ray_event((x, y), land, domain)
    if t_ev > 1 and not domain.contains(np.array([land]))[0]:
        t_ev, kind = 1.0, "wall"
    if t_ev == 0 and kind == "goal":  # on the goal circle heading in: already in the goal
        return [], rate, 1.0, None
    if t_ev <= 1:
        return [], rate / max(t_ev, 1e-9 * h / delta), (1.0 if kind == "goal" else 0.0), f

    def at(node, weight):
        return [((node[0], node[1], ks[0]), weight * (1 - f)), ((node[0], node[1], ks[1]), weight * f)]

    ina, inb = labels[na] == INTERIOR, labels[nb] == INTERIOR
    if ina and not inb:
        o_xy = (grid.x[nb[0]], grid.y[nb[1]])
        tc, kc = _ray_event(land, o_xy, domain)
        heading = th0 + turn
        cx, cy = domain.goal.center
        wx, wy = land[0] + tc * (o_xy[0] - land[0]), land[1] + tc * (o_xy[1] - land[1])
        if math.isfinite(tc) and kc == "goal" and math.cos(heading) * (wx - cx) + math.sin(heading) * (wy - cy) >= 0:
            # grazing the goal: its value is the wrong limit there; nearer, or the interior bracket
            if cells > 1:
                return _slow_transport(grid, labels, domain, i, j, k, cells - 1, speed, omega)
            return at(na, rate), 0.0, 0.0, f
        if math.isfinite(tc):
            pos = t * h
            lam = pos / (pos + tc * (h - pos))
            return at(na, rate * (1 - lam)), rate * lam, (1.0 if kc == "goal" else 0.0), f
    if inb and not ina:
        if cells > 1:
            return _slow_transport(grid, labels, domain, i, j, k, cells - 1, speed, omega)
        return at(nb, rate), 0.0, 0.0, f
    if _slow_touch((x, y), land, domain):  # exactly tangent to the goal: reaches it with probability 1/2
        return at(na, 0.5 * rate * (1 - t)) + at(nb, 0.5 * rate * t), 0.5 * rate, 1.0, f
    return at(na, rate * (1 - t)) + at(nb, rate * t), 0.0, 0.0, f


def _slow_touch(p, q, domain):
    """Whether segment p→q touches the goal circle without entering it (to round-off)."""
    (cx, cy), r = domain.goal.center, domain.goal.radius
    dx, dy = q[0] - p[0], q[1] - p[1]
    t = ((cx - p[0]) * dx + (cy - p[1]) * dy) / (dx * dx + dy * dy)  # closest approach
    near = (p[0] + t * dx - cx) ** 2 + (p[1] + t * dy - cy) ** 2
    start = (p[0] - cx) ** 2 + (p[1] - cy) ** 2
    return 0 <= t <= 1 and abs(near - r * r) <= 1e-9 * r * r and start >= r * r * (1 - 1e-9)


def slow_aligned(grid, labels, domain, cells, speed, sigma, omega):
    """The aligned scheme's rates, written out node by node (goal value 1): arcs carry the turn
    rate, θ moves on its own only by the noise, whose diffusion rate gives up the heading variance
    f(1 − f)Δθ² per jump of the landing's interpolation between headings. ``speed`` and ``omega``
    are numbers or both functions of the state (x, y, θ)."""
    nt = grid.n_theta
    dth = 2 * math.pi / nt
    D = 0.5 * sigma**2 / dth**2

    def jumps_of(i, j, k):
        q = (grid.x[i], grid.y[j], dth * k)
        v, om = (speed(q), omega(q)) if callable(speed) else (speed, omega)
        more, exit_rate, exit_val, f = _slow_transport(grid, labels, domain, i, j, k, cells, v, om)
        Dk = 0.0 if f is None else max(D - 0.5 * f * (1 - f) * sum(w for _, w in more), 0.0)
        return [((i, j, (k + 1) % nt), Dk), ((i, j, (k - 1) % nt), Dk)] + more, exit_rate, exit_val

    return dense_system(grid, labels, jumps_of)


# the entry-by-entry comparisons run on tiny grids (nθ = 8, h = 10 mm), far too few headings for
# the noise: every rule is exercised there, and the resolution warning is expected
TINY_GRID = pytest.mark.filterwarnings("ignore::srhc_pde.core.errors.HeadingResolutionWarning")


@TINY_GRID
@pytest.mark.parametrize("omega", [0.2, -0.6])
@pytest.mark.parametrize("cells", [1, 3])
@pytest.mark.parametrize("name", ["left", "straight"])
def test_aligned_matches_slow_reference(domains, name, cells, omega):
    d = domains[name]
    grid = make_grid(d, h=10.0, n_theta=8)
    labels = classify_nodes(grid, d)
    scheme = "aligned" if cells == 3 else f"aligned{cells}"
    sysm = build_system(grid, labels, 20.0, 0.25, omega, scheme=scheme, domain=d)
    A_ref, b_ref = slow_aligned(grid, labels, d, cells, 20.0, 0.25, omega)
    assert np.allclose(sysm.A.toarray(), A_ref, rtol=1e-12, atol=1e-10)
    assert np.allclose(sysm.b, b_ref, rtol=1e-12, atol=1e-10)


@TINY_GRID
def test_aligned_varying_coefficients_match_slow_reference(domains):
    """Per-node speed and turn rate (a closed-loop policy) take the per-row arc path."""
    d = domains["right"]
    grid = make_grid(d, h=10.0, n_theta=8)
    labels = classify_nodes(grid, d)

    def speed(q):
        return 12.0 + 8.0 * (np.cos(q[2]) > 0)

    def omega(q):
        return np.where(np.asarray(q[1]) > -40.0, -0.6, 0.2) * (np.sin(q[2]) >= 0)

    def vec(fun):
        return lambda Q: np.array([fun(tuple(r)) for r in Q], dtype=float)

    sysm = build_system(grid, labels, vec(speed), 0.25, vec(omega), scheme="aligned", domain=d)
    A_ref, b_ref = slow_aligned(grid, labels, d, 3, lambda q: float(speed(q)), 0.25, lambda q: float(omega(q)))
    assert np.allclose(sysm.A.toarray(), A_ref, rtol=1e-12, atol=1e-10)
    assert np.allclose(sysm.b, b_ref, rtol=1e-12, atol=1e-10)


def test_quadrant_ordering_is_the_group_major_lattice_order(domains):
    """The ordering built from the planar order and the headings equals its definition, the stable
    sort by (heading quadrant, x, y or y reversed, θ), and sweeps every transport jump downstream."""
    from srhc_pde.numerics.orderings import quadrant_ordering

    d = domains["left"]
    grid = make_grid(d, h=5.0, n_theta=16)
    labels = classify_nodes(grid, d)
    u = grid.nodes_labelled(labels, INTERIOR)
    perm, bounds, forward = quadrant_ordering(grid, u)
    i, j, k = grid.unravel(u)
    c, s = np.cos(grid.theta)[k], np.sin(grid.theta)[k]
    east, north = c >= -1e-12, s >= -1e-12
    group = np.where(~east & ~north, 0, np.where(east & north, 1, np.where(~east & north, 2, 3)))
    key = grid.ravel(group * grid.nx + i, np.where(group >= 2, grid.ny - 1 - j, j), k)
    assert np.array_equal(perm, np.argsort(key, kind="stable"))
    assert list(bounds) == [0, *np.cumsum(np.bincount(group, minlength=4))]
    # in that order every transport target of a row comes before it (forward groups) or after it
    A = build_system(grid, labels, 20.0, 0.25, scheme="aligned", domain=d).A.tocoo()
    pos = np.empty(len(u), dtype=np.int64)
    pos[perm] = np.arange(len(u))
    same_heading = k[A.row] == k[A.col]
    off = (A.row != A.col) & same_heading
    g = group[A.row[off]]
    ahead = pos[A.col[off]] - pos[A.row[off]]
    assert np.all(np.where(forward[g], ahead < 0, ahead > 0))


@pytest.mark.parametrize("scheme", ["aligned", "upwind"])
@pytest.mark.parametrize("from_tables", [True, False])
def test_goal_data_given_after_assembly_give_the_same_system(domains, scheme, from_tables):
    """goal_value=DEFERRED: the matrix is the same, b and the node values lack the goal's data
    (here all zero: the walls' data are 0), and with_goal adds them: b equal to 1e-15 relative and the node values exactly
    those assembled with the goal data, for a goal value that varies over the goal."""
    from srhc_pde.numerics.assembly import DEFERRED, Discretization

    d = domains["left"]
    grid = make_grid(d, 4.0, 16)
    labels = classify_nodes(grid, d)
    goal = lambda q: 0.5 + 0.4 * np.cos(q[:, 2]) * np.sin(q[:, 0] / 50.0)  # noqa: E731

    def system(goal_value):
        return Discretization(grid, labels, 100.0, 0.5, goal_value=goal_value, scheme=scheme, domain=d,
                              from_tables=from_tables).system()

    want, later = system(goal), system(DEFERRED)
    assert want.goal is None and len(later.goal.rows) > 0
    assert (want.A != later.A).nnz == 0
    assert np.all(later.node_values.dense() == 0.0) and np.all(later.b == 0.0)  # the walls' data are 0
    got = later.with_goal(goal)
    assert got.goal is None and np.allclose(got.b, want.b, rtol=1e-15, atol=1e-15 * np.abs(want.b).max())
    assert np.array_equal(got.node_values.dense(), want.node_values.dense())


def test_assembly_turns_numpys_huge_pages_off_only_while_it_runs():
    from srhc_pde.numerics.assembly import small_pages

    switch = np._core.multiarray._set_madvise_hugepage  # returns the setting it replaces
    before = switch(True)
    try:
        with small_pages():
            assert switch(False) is False  # off inside
        assert switch(True) is True  # and back on after
        with pytest.raises(RuntimeError), small_pages():
            raise RuntimeError("an assembly that fails")
        assert switch(True) is True  # restored after an error too
    finally:
        switch(before)


def test_a_levels_unknowns_are_in_its_systems_order_also_once_its_system_is_dropped(domains, model):
    """The sweep solver's orderings and the quadrant ordering of a flat system come from
    level_unknowns: in the system's own order (the sweep order for rows from tables), also at a
    coarse level whose system the multigrid did not keep (``operator``)."""
    from srhc_pde.numerics.assembly import Discretization

    d = domains["left"]
    grid = make_grid(d, h=4.0, n_theta=16)
    labels = classify_nodes(grid, d)
    for tables in (None, False):
        fam = Discretization(grid, labels, model.v, model.sigma, scheme="aligned", domain=d, from_tables=tables)
        ref = Discretization(grid, labels, model.v, model.sigma, scheme="aligned", domain=d, from_tables=tables)
        assert (fam.sweep_order() is None) == (tables is False)
        assert np.array_equal(fam.level_unknowns(16), fam.system().unknowns)
        fam.operator(8)
        assert 8 not in fam._systems and np.array_equal(fam.level_unknowns(8), ref.system(8).unknowns)


def test_overlapping_assemblies_restore_numpys_huge_page_switch_once_all_are_out():
    import threading

    from srhc_pde.numerics.assembly import small_pages

    switch = np._core.multiarray._set_madvise_hugepage
    before = switch(True)
    inside, leave = threading.Event(), threading.Event()

    def other():
        with small_pages():
            inside.set()
            leave.wait(5)

    try:
        t = threading.Thread(target=other)
        with small_pages():
            t.start()
            assert inside.wait(5)
        assert switch(False) is False  # the other thread is still assembling: still off
        leave.set()
        t.join(5)
        assert switch(True) is True  # both out: back on
    finally:
        leave.set()
        switch(before)


def test_a_coarse_level_assembled_on_another_thread_silences_only_its_own_heading_warnings():
    """level_warnings drops a coarse level's HeadingResolutionWarning in its own thread only: the
    grid's own level, assembled meanwhile on this one, still warns (the warnings module's filters
    are process-wide: an "ignore" filter there, as before, silenced this thread's too)."""
    import threading
    import warnings

    from srhc_pde.core.errors import HeadingResolutionWarning, warn_heading_resolution
    from srhc_pde.numerics.assembly import level_warnings

    inside, leave = threading.Event(), threading.Event()

    def coarse_level():
        with level_warnings(8, 32):
            inside.set()
            leave.wait(5)
            warn_heading_resolution("the coarse level's")

    t = threading.Thread(target=coarse_level)
    t.start()
    try:
        assert inside.wait(5)
        with warnings.catch_warnings(record=True) as caught:  # (adds no filter of its own)
            with level_warnings(32, 32):
                warn_heading_resolution("the fine level's")
            leave.set()
            t.join(5)
    finally:
        leave.set()
        t.join(5)
    assert [str(w.message) for w in caught if w.category is HeadingResolutionWarning] == ["the fine level's"]


@pytest.mark.parametrize("tables", [None, False])
def test_coarse_levels_assembled_ahead_are_the_levels_assembled_in_turn(domains, model, tables, monkeypatch):
    """Discretization.assemble_ahead writes the coarse levels on a second thread (where the process
    has two: SRHC_PDE_THREADS here); operator,
    sweep_order and level_unknowns then give exactly what assembling them in turn gives, and the
    solve is the same to the last bit."""
    from srhc_pde.numerics.assembly import Discretization
    from srhc_pde.numerics.solvers import make_solver

    d = domains["left"]
    grid = make_grid(d, h=4.0, n_theta=32)
    labels = classify_nodes(grid, d)
    fams = [Discretization(grid, labels, model.v, model.sigma, scheme="aligned", domain=d, from_tables=tables)
            for _ in range(2)]
    slv = make_solver("angular", coarsest=8)
    monkeypatch.setenv("SRHC_PDE_THREADS", "1")
    slv.assemble_ahead(fams[0])
    assert not fams[0]._ahead  # one thread: the levels are assembled in turn, by the set-up
    monkeypatch.setenv("SRHC_PDE_THREADS", "2")
    slv.assemble_ahead(fams[0])
    assert sorted(fams[0]._ahead) == [8, 16]
    xs = []
    for fam in fams:
        system = fam.system()
        xs.append(slv(system.A, system.b, family=fam)[0])
    for nt in (8, 16):
        assert nt not in fams[0]._ahead
        assert np.array_equal(fams[0].level_unknowns(nt), fams[1].level_unknowns(nt))
        assert (fams[0].sweep_order(nt) is None) == (tables is False)
    assert np.array_equal(xs[0], xs[1])
    a, b = (f.operator(8, np.float32) for f in fams)
    assert a.dtype == np.float32 and (a != b).nnz == 0
