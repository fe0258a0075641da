import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from srhc_pde.core.geometry import (
    Pose,
    Region,
    circle_entry,
    points_in_polygon,
    segment_crossing,
    self_intersections,
    signed_area,
)

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])


def test_signed_area_orientation():
    assert signed_area(SQUARE) == pytest.approx(100.0)
    assert signed_area(SQUARE[::-1]) == pytest.approx(-100.0)


def test_region_with_hole_contains_and_area():
    hole = np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]])
    r = Region(SQUARE, (hole,))
    assert r.area == pytest.approx(96.0)
    pts = np.array([[1, 1], [5, 5], [11, 5], [3, 5]], float)
    assert r.contains(pts).tolist() == [True, False, False, True]
    assert signed_area(r.outer) > 0 and signed_area(r.holes[0]) < 0


def test_points_in_polygon_nonconvex():
    L = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    pts = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5]])
    assert points_in_polygon(pts, L).tolist() == [True, True, True, False]


def test_self_intersections():
    bowtie = np.array([[0, 0], [1, 1], [1, 0], [0, 1]], float)
    assert self_intersections(bowtie)
    assert not self_intersections(SQUARE)


def test_collinear_edges_apart_do_not_meet_once_rotated():
    # a re-planner's recovery leg (bench_replan seed 10044): edges 1 and 11 lie on one line, 100 mm
    # apart; placed in the world (rotated by -50 deg) round-off made them "meet", and the
    # re-planner Stopped on every step until the run's time ran out
    leg = np.array([[-159.749998, 69.749998], [-159.749998, -69.749998], [-62.567278, -69.749998],
                    [-40.405361, -43.338454], [-31.039656, -35.82168], [-20.980865, -32.88981],
                    [-19.101773, -34.810351], [-12.670465, -39.209839], [-5.504435, -42.270106],
                    [2.120929, -43.873548], [8.248698, -43.940394], [39.007386, -69.749998],
                    [119.749998, -69.749998], [119.749998, 69.749998]])
    assert not self_intersections(leg)
    for phi in np.radians([-50.0, 10.0, 37.0, 133.0]):
        assert not self_intersections(Pose(509.19587056307125, 727.7428553847375, phi).points_to_world(leg))
    # collinear edges that overlap, or a vertex on a non-adjacent edge, still meet
    overlap = np.array([[0, 0], [4, 0], [4, 1], [3, 1], [3, 0], [1, 0], [1, 2], [0, 2]], float)
    assert self_intersections(overlap)
    assert self_intersections(Pose(7.0, -3.0, 0.7).points_to_world(overlap))


def _self_intersections_by_loops(vertices):
    """The pair-by-pair reference of :func:`self_intersections` (its implementation before it was vectorized)."""
    e = np.stack([vertices, np.roll(vertices, -1, axis=0)], axis=1)
    n = len(e)
    tol = 1e-12 * max(1.0, float(np.ptp(vertices))) ** 2

    def orient(a, b, c):
        o = float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
        return 0.0 if abs(o) <= tol else o

    bad = []
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            (a, b), (c, d) = e[i], e[j]
            o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
            if o1 * o2 <= 0 and o3 * o4 <= 0:
                if o1 == o2 == 0 and (max(a[0], b[0]) < min(c[0], d[0]) or max(c[0], d[0]) < min(a[0], b[0])
                                      or max(a[1], b[1]) < min(c[1], d[1]) or max(c[1], d[1]) < min(a[1], b[1])):
                    continue
                bad.append((i, j))
    return bad


def test_self_intersections_match_the_pair_by_pair_reference(monkeypatch):
    """Random polygons on a coarse lattice (many collinear, touching and crossing edges), rotated,
    pair for pair and in order as the loop reference; also when the pairs are tested a few at a time."""
    import srhc_pde.core.geometry as geometry

    for at_once in (geometry.SELF_INTERSECTION_PAIRS, 3):
        monkeypatch.setattr(geometry, "SELF_INTERSECTION_PAIRS", at_once)
        rng = np.random.default_rng(7)
        found = 0
        for trial in range(300):
            v = rng.integers(0, 5, size=(int(rng.integers(3, 12)), 2)).astype(float)
            if trial % 3 == 0:
                v = Pose(3.0, -2.0, float(rng.uniform(-np.pi, np.pi))).points_to_world(v)
            expect = _self_intersections_by_loops(v)
            assert self_intersections(v) == expect, v
            found += bool(expect)
        assert 50 < found < 300  # both kinds were tested


def test_segment_crossing_first_hit():
    edges = Region(SQUARE).edges
    p0 = np.array([[5.0, 5.0], [5.0, 5.0], [1.0, 1.0]])
    p1 = np.array([[15.0, 5.0], [6.0, 5.0], [-1.0, -1.0]])
    t = segment_crossing(p0, p1, edges)
    assert t[0] == pytest.approx(0.5)
    assert np.isinf(t[1])
    assert t[2] == pytest.approx(0.5)


def test_circle_entry():
    p0 = np.array([[0.0, 0.0], [0.0, 5.0], [2.0, 0.0], [0.0, 0.0]])
    p1 = np.array([[10.0, 0.0], [10.0, 5.0], [3.0, 0.0], [1.0, 0.0]])
    t = circle_entry(p0, p1, (5.0, 0.0), 1.0)
    assert t[0] == pytest.approx(0.4)
    assert np.isinf(t[1])
    assert np.isinf(t[2]) and np.isinf(t[3])


def test_circle_entry_grazing_and_on_the_circle():
    """A segment tangent to the circle (a lattice line tangent to the goal) does not enter it; one
    cutting it by a micron does; from a point on the circle it enters at once only heading in."""
    c, r = (100.0, -130.0), 20.0
    p0 = np.array([[90.0, -150.0], [90.0, -149.999], [100.0, -150.0], [100.0, -150.0], [100.0, -150.0]])
    p1 = np.array([[110.0, -150.0], [110.0, -149.999], [103.0, -150.0], [100.0, -147.0], [100.0, -153.0]])
    t = circle_entry(p0, p1, c, r)
    assert np.isinf(t[0])
    assert 0.45 < t[1] < 0.55
    assert np.isinf(t[2]) and t[3] == 0.0 and np.isinf(t[4])


@settings(max_examples=50, deadline=None)
@given(st.floats(-500, 500), st.floats(-500, 500), st.floats(-10, 10),
       st.lists(st.tuples(st.floats(-300, 300), st.floats(-300, 300), st.floats(-7, 7)), min_size=1, max_size=5))
def test_pose_round_trip(x, y, phi, states):
    pose = Pose(x, y, phi)
    q = np.array(states)
    back = pose.to_local(pose.to_world(q))
    assert np.allclose(back, q, atol=1e-8)


def test_pose_places_local_axis():
    pose = Pose(100.0, 50.0, np.pi / 2)
    w = pose.to_world([[10.0, 0.0, 0.0]])
    assert np.allclose(w, [[100.0, 60.0, np.pi / 2]])


def _many_edged_region():
    """A 48-gon room (radius 100 mm) with a 24-gon hole and a square hole: above BRUTE_FORCE_EDGES."""
    a = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    outer = np.column_stack([100 * np.cos(a), 70 * np.sin(a)])
    b = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.column_stack([30 + 15 * np.cos(b), 10 + 15 * np.sin(b)])
    square = np.array([[-50.0, -20.0], [-30.0, -20.0], [-30.0, 0.0], [-50.0, 0.0]])
    return Region(outer, (ring, square))


def test_indexed_geometry_matches_every_pair(monkeypatch):
    """Above BRUTE_FORCE_EDGES edges, crossings, distances and containment test only the pairs
    whose boxes meet: the results equal the all-pairs ones exactly, also for segments and points
    on edges and vertices (round-off cases)."""
    import srhc_pde.core.geometry as geometry

    region = _many_edged_region()
    e = region.edges
    assert len(e) > geometry.BRUTE_FORCE_EDGES
    rng = np.random.default_rng(5)
    n = 20_000
    p0 = rng.uniform([-110, -80], [110, 80], (n, 2))
    ang = rng.uniform(0, 2 * np.pi, n)
    p1 = p0 + rng.uniform(0, 20, (n, 1)) * np.column_stack([np.cos(ang), np.sin(ang)])
    k = rng.integers(0, len(e), 600)
    p1[:300] = e[k[:300], 0] + rng.uniform(0, 1, (300, 1)) * (e[k[:300], 1] - e[k[:300], 0])  # ending on an edge
    p0[300:600] = e[k[300:], 0]  # starting on a vertex
    p0[600:700] = np.round(p0[600:700])
    fast = (segment_crossing(p0, p1, e), region.near_boundary(p0, 7.5), region.distance_to_boundary(p0, upto=12.0),
            region.contains(np.concatenate([p0, e[:, 0], e.mean(axis=1)])))
    monkeypatch.setattr(geometry, "BRUTE_FORCE_EDGES", 10**9)
    full = region.distance_to_boundary(p0)
    pts = np.concatenate([p0, e[:, 0], e.mean(axis=1)])
    inside = points_in_polygon(pts, region.outer)
    for h in region.holes:
        inside &= ~points_in_polygon(pts, h)
    slow = (segment_crossing(p0, p1, e), full <= 7.5, np.minimum(full, 12.0), inside)
    for f, s in zip(fast, slow):
        assert np.array_equal(f, s)
    assert np.isfinite(slow[0]).sum() > 1000 and 0 < slow[1].sum() < n and 0 < slow[3].sum() < len(pts)
