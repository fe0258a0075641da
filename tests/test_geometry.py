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
