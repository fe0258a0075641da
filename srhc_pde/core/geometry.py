"""Planar geometry: polygons with holes, ray/segment crossings, SE(2) poses.

numpy and the standard library only: the robot runtime imports this module.
Polygons are ``(n, 2)`` float arrays of vertices in mm without a repeated last vertex.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Region",
    "Pose",
    "signed_area",
    "points_in_polygon",
    "self_intersections",
    "segment_crossing",
    "CIRCLE_TOL",
    "circle_entry",
    "circle_touch",
    "wrap_angle",
    "planar_pose",
]


def planar_pose(position, quaternion, up: str = "z") -> tuple[np.ndarray, np.ndarray]:
    """Planar ``(x, y)`` ``(n, 2)`` and heading ``(n,)`` of 3D poses: positions ``(n, 3)`` and unit
    quaternions ``(n, 4)`` as x, y, z, w, the heading being the body x axis's direction in the
    horizontal plane of the ``up`` axis (right-handed: z up → (x, y); y up → (x, −z); x up → (y, z))."""
    p, q = np.asarray(position, float), np.asarray(quaternion, float)
    x, y, z, w = (q[:, i] for i in range(4))
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite rows give NaN, which callers reject
        fx, fy, fz = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)  # R(q) e_x
    if up == "z":
        return p[:, [0, 1]], np.arctan2(fy, fx)
    if up == "y":
        return np.column_stack([p[:, 0], -p[:, 2]]), np.arctan2(-fz, fx)
    if up == "x":
        return p[:, [1, 2]], np.arctan2(fz, fy)
    from .errors import ArgumentError

    raise ArgumentError(f"up axis must be x, y or z, got {up!r}")


def wrap_angle(theta):
    """Angles wrapped to [-π, π)."""
    return (np.asarray(theta, float) + np.pi) % (2 * np.pi) - np.pi


def signed_area(vertices: np.ndarray) -> float:
    """Shoelace area, positive for counter-clockwise vertex order (mm²)."""
    x, y = vertices[:, 0], vertices[:, 1]
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite vertices give NaN, which callers reject
        return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _edges(vertices: np.ndarray) -> np.ndarray:
    return np.stack([vertices, np.roll(vertices, -1, axis=0)], axis=1)


def points_in_polygon(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Crossing-number test for ``(n, 2)`` points against one polygon.

    Points exactly on an edge may land on either side; callers that care about the
    boundary treat it separately (the domain boundary carries g = 0 anyway).
    """
    px, py = points[:, 0], points[:, 1]
    inside = np.zeros(len(points), dtype=bool)
    for (x0, y0), (x1, y1) in _edges(vertices):
        if y0 == y1:
            continue
        straddles = (y0 > py) != (y1 > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
        inside ^= straddles & (px < x_cross)
    return inside


#: Edge pairs :func:`self_intersections` tests at once.
SELF_INTERSECTION_PAIRS = 1 << 20


def _orient(a, b, c):
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])


def self_intersections(vertices: np.ndarray) -> list[tuple[int, int]]:
    """Pairs of non-adjacent edges ``(i, j)``, ``i < j`` in increasing order, that touch or cross
    (edge i joins vertex i to i+1).

    An orientation within round-off of zero (1e-12 of the polygon's span squared) counts as zero,
    so collinear edges apart on their line do not meet however the polygon was rotated. The pairs
    are tested together, :data:`SELF_INTERSECTION_PAIRS` at a time."""
    e = _edges(np.asarray(vertices, dtype=float))
    n = len(e)
    tol = 1e-12 * max(1.0, float(np.ptp(vertices))) ** 2
    pairs_i, pairs_j = np.triu_indices(n, k=2)  # non-adjacent, in increasing order
    keep = ~((pairs_i == 0) & (pairs_j == n - 1))  # the first and last edges are adjacent too
    pairs_i, pairs_j = pairs_i[keep], pairs_j[keep]
    bad = []
    for first in range(0, len(pairs_i), SELF_INTERSECTION_PAIRS):
        i, j = pairs_i[first:first + SELF_INTERSECTION_PAIRS], pairs_j[first:first + SELF_INTERSECTION_PAIRS]
        a, b, c, d = e[i, 0], e[i, 1], e[j, 0], e[j, 1]
        o1, o2, o3, o4 = (np.where(np.abs(o) <= tol, 0.0, o)
                          for o in (_orient(a, b, c), _orient(a, b, d), _orient(c, d, a), _orient(c, d, b)))
        meet = (o1 * o2 <= 0) & (o3 * o4 <= 0)
        # collinear disjoint segments satisfy the sign test too: check the boxes
        lo_ab, hi_ab = np.minimum(a, b), np.maximum(a, b)
        lo_cd, hi_cd = np.minimum(c, d), np.maximum(c, d)
        apart = (o1 == 0) & (o2 == 0) & np.any((hi_ab < lo_cd) | (hi_cd < lo_ab), axis=1)
        hit = meet & ~apart
        bad += list(zip(i[hit].tolist(), j[hit].tolist()))
    return bad


#: :func:`segment_crossing` and :meth:`Region.near_boundary` test every pair at once up to this many
#: edges, and above it each edge only against the segments (points) whose bounding boxes meet its
#: own (the same pairs' arithmetic, so the same results).
BRUTE_FORCE_EDGES = 16


def _by_x(lo: np.ndarray, hi: np.ndarray, edges: np.ndarray, pad: float):
    """For each edge, the indices of the boxes ``[lo, hi]`` (``(n, 2)`` each) that meet the edge's
    bounding box grown by ``pad`` (plus a round-off margin), found through the boxes sorted by
    their low x: ``(edge index, indices)`` pairs, edges that meet no box left out."""
    order = np.argsort(lo[:, 0], kind="stable")
    xs = lo[order, 0]
    width = float((hi[:, 0] - lo[:, 0]).max())
    scale = max(1.0, float(np.abs(edges).max()), float(np.abs(lo).max()), float(np.abs(hi).max()))
    pad = pad + 1e-9 * scale
    elo, ehi = edges.min(axis=1) - pad, edges.max(axis=1) + pad
    first = np.searchsorted(xs, elo[:, 0] - width, side="left")
    last = np.searchsorted(xs, ehi[:, 0], side="right")
    for k in np.flatnonzero(last > first):
        cand = order[first[k]:last[k]]
        meet = (hi[cand, 0] >= elo[k, 0]) & (lo[cand, 1] <= ehi[k, 1]) & (hi[cand, 1] >= elo[k, 1])
        if meet.any():
            yield k, cand[meet]


def _crossing_t(p0, d, a, e):
    """Parameter t of segments ``p0 + t d`` where they cross edges ``a + s e`` (broadcast), inf for none."""
    denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    w0 = a[..., 0] - p0[..., 0]
    w1 = a[..., 1] - p0[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w0 * e[..., 1] - w1 * e[..., 0]) / denom
        s = (w0 * d[..., 1] - w1 * d[..., 0]) / denom
    hit = (denom != 0) & (t >= 0) & (t <= 1) & (s >= 0) & (s <= 1)
    return np.where(hit, t, np.inf)


def segment_crossing(p0: np.ndarray, p1: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """First crossing of segments ``p0 → p1`` with a set of edges.

    Parameters
    ----------
    p0, p1 : (n, 2) arrays
        Segment start and end points (mm).
    edges : (m, 2, 2) array
        Edge end points.

    Returns
    -------
    (n,) array
        The smallest parameter ``t ∈ [0, 1]`` at which the segment meets an edge,
        ``inf`` where it meets none. Above :data:`BRUTE_FORCE_EDGES` edges only the pairs whose
        bounding boxes meet are tested (the re-planning room less the half-width, 74 edges,
        200 000 segments: 6–9× faster for 4–17 mm segments, the jumps of the schemes, and 3× for
        300 mm ones).
    """
    p0, p1, edges = np.asarray(p0, float), np.asarray(p1, float), np.asarray(edges, float)
    d = p1 - p0  # (n,2)
    if len(edges) == 0 or len(p0) == 0:
        return np.full(len(p0), np.inf)
    a = edges[:, 0, :]  # (m,2)
    e = edges[:, 1, :] - a  # (m,2)
    if len(edges) <= BRUTE_FORCE_EDGES:
        return _crossing_t(p0[:, None], d[:, None], a[None], e[None]).min(axis=1)
    out = np.full(len(p0), np.inf)
    for k, c in _by_x(np.minimum(p0, p1), np.maximum(p0, p1), edges, 0.0):
        out[c] = np.minimum(out[c], _crossing_t(p0[c], d[c], a[k], e[k]))
    return out


#: Points within CIRCLE_TOL · r² of r² in squared distance from a circle's centre are on the circle.
CIRCLE_TOL = 1e-9


def _circle_quadratic(p0, p1, center, radius):
    """``|p0 + t (p1 − p0) − center|² − radius² = a t² + b t + cc`` per segment, its discriminant,
    and the round-off band ``tol`` (in mm², ~1e-9 r²) within which a point is on the circle."""
    d = p1 - p0
    f = p0 - np.asarray(center, float)
    a = np.einsum("ij,ij->i", d, d)
    b = 2 * np.einsum("ij,ij->i", f, d)
    cc = np.einsum("ij,ij->i", f, f) - radius**2
    return a, b, cc, b * b - 4 * a * cc, CIRCLE_TOL * radius**2


def circle_entry(p0: np.ndarray, p1: np.ndarray, center, radius: float) -> np.ndarray:
    """Smallest ``t ∈ [0, 1]`` where the segment ``p0 → p1`` enters the closed disc, ``inf`` if none.

    A segment that only grazes the circle (tangent to it, to round-off) does not enter: the set of
    exactly tangent rays has no weight for the noisy robot, but lattice lines are tangent to a
    disc with a centre and radius in whole grid steps, and counting those touches as hits made
    every node on such a line a certain hit. A start point on the circle enters at ``t = 0`` when
    the segment heads into the disc and not at all when it heads along or away from it.
    """
    a, b, cc, disc, tol = _circle_quadratic(p0, p1, center, radius)
    out = np.full(len(p0), np.inf)
    out[(cc < -tol) | ((np.abs(cc) <= tol) & (b < 0))] = 0.0
    ok = (cc > tol) & (a > 0) & (disc > 4 * a * tol)  # crossing the circle, not touching it
    t = (-b[ok] - np.sqrt(disc[ok])) / (2 * a[ok])
    out[ok] = np.where((t >= 0) & (t <= 1), t, np.inf)
    return out


def circle_touch(p0: np.ndarray, p1: np.ndarray, center, radius: float) -> np.ndarray:
    """Where the segment ``p0 → p1`` touches the circle without entering the disc (tangent to it,
    to the round-off of :func:`circle_entry`): ``t ∈ [0, 1]`` of the tangent point, ``inf`` if none."""
    a, b, cc, disc, tol = _circle_quadratic(p0, p1, center, radius)
    ok = (a > 0) & (cc >= -tol) & (np.abs(disc) <= 4 * a * tol) & (b <= 0)
    out = np.full(len(p0), np.inf)
    t = -b[ok] / (2 * a[ok])
    out[ok] = np.where(t <= 1, t, np.inf)
    return out


@dataclass(frozen=True)
class Region:
    """A polygon with polygonal holes (obstacles), in mm.

    The outer boundary is stored counter-clockwise and holes clockwise, whatever
    order they were given in.
    """

    outer: np.ndarray
    holes: tuple = field(default_factory=tuple)

    def __post_init__(self):
        outer = np.array(self.outer, dtype=float).reshape(-1, 2)
        if signed_area(outer) < 0:
            outer = outer[::-1]
        holes = []
        for h in self.holes:
            h = np.array(h, dtype=float).reshape(-1, 2)
            if signed_area(h) > 0:
                h = h[::-1]
            holes.append(h)
        outer.setflags(write=False)
        for h in holes:
            h.setflags(write=False)
        object.__setattr__(self, "outer", outer)
        object.__setattr__(self, "holes", tuple(holes))
        edges = np.concatenate([_edges(v) for v in (outer, *holes)], axis=0)
        edges.setflags(write=False)
        object.__setattr__(self, "_edge_array", edges)

    @property
    def loops(self) -> tuple:
        """Outer boundary followed by the holes."""
        return (self.outer,) + self.holes

    @property
    def edges(self) -> np.ndarray:
        """All boundary edges, ``(m, 2, 2)`` (read-only)."""
        return self._edge_array

    @property
    def area(self) -> float:
        """Area in mm² (holes subtracted)."""
        return signed_area(self.outer) + sum(signed_area(h) for h in self.holes)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the outer boundary."""
        lo, hi = self.outer.min(axis=0), self.outer.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def contains(self, points) -> np.ndarray:
        """Boolean mask of ``(n, 2)`` points inside the region (outside every hole)."""
        pts = np.asarray(points, float).reshape(-1, 2)
        inside = points_in_polygon(pts, self.outer)
        for h in self.holes:  # only the points in the hole's bounding box (grown by a round-off
            # margin) can be in it: outside the box a point's crossing number is even
            lo, hi = h.min(axis=0), h.max(axis=0)
            pad = 1e-9 * max(1.0, float(np.abs(h).max()))
            box = np.flatnonzero((pts[:, 0] >= lo[0] - pad) & (pts[:, 0] <= hi[0] + pad)
                                 & (pts[:, 1] >= lo[1] - pad) & (pts[:, 1] <= hi[1] + pad))
            inside[box] &= ~points_in_polygon(pts[box], h)
        return inside

    def distance_to_boundary(self, points, upto: float | None = None) -> np.ndarray:
        """Euclidean distance (mm) from ``(n, 2)`` points to the nearest boundary edge.

        With ``upto``, distances of ``upto`` or more come back as ``upto`` (the others exactly as
        without it), and above :data:`BRUTE_FORCE_EDGES` edges each edge is measured only to the
        points in its bounding box grown by ``upto``."""
        pts = np.asarray(points, float).reshape(-1, 2)
        e = self.edges
        a, ab = e[:, 0], e[:, 1] - e[:, 0]
        L2 = np.einsum("ij,ij->i", ab, ab)
        if upto is not None and len(e) > BRUTE_FORCE_EDGES and len(pts):
            out = np.full(len(pts), float(upto))
            for k, c in _by_x(pts, pts, e, float(upto)):
                p = pts[c]
                t = np.clip(((p - a[k]) * ab[k]).sum(-1) / L2[k], 0, 1)
                out[c] = np.minimum(out[c], np.sqrt(((p - a[k] - t[:, None] * ab[k]) ** 2).sum(-1)))
            return out
        if upto is not None:
            return np.minimum(self.distance_to_boundary(pts), float(upto))
        out = np.empty(len(pts))
        step = max(1, 2_000_000 // len(e))  # bound the (points x edges) temporaries
        for s in range(0, len(pts), step):
            p = pts[s : s + step, None, :]
            t = np.clip(((p - a[None]) * ab[None]).sum(-1) / L2[None], 0, 1)
            out[s : s + step] = np.sqrt(((p - a[None] - t[..., None] * ab[None]) ** 2).sum(-1)).min(axis=1)
        return out

    def near_boundary(self, points, radius: float) -> np.ndarray:
        """Boolean mask of ``(n, 2)`` points within ``radius`` (mm) of a boundary edge: the same as
        ``distance_to_boundary(points) <= radius``, the edges measured only to the points near them."""
        return self.distance_to_boundary(points, upto=np.nextafter(float(radius), np.inf)) <= radius

    def mirrored_y(self) -> "Region":
        """The region reflected in the x axis (y → −y)."""
        flip = np.array([1.0, -1.0])
        return Region(self.outer * flip, tuple(h * flip for h in self.holes))

    def digest(self) -> str:
        """Stable hash of the geometry (vertex coordinates rounded to 1e-9 mm)."""
        hsh = hashlib.sha256()
        for loop in self.loops:
            hsh.update(np.round(loop, 9).astype("<f8").tobytes())
            hsh.update(b"|")
        return hsh.hexdigest()[:16]


@dataclass(frozen=True)
class Pose:
    """An SE(2) placement: a local frame with origin ``(x, y)`` mm and heading ``phi`` rad in the world."""

    x: float = 0.0
    y: float = 0.0
    phi: float = 0.0

    def to_local(self, q) -> np.ndarray:
        """World states ``(n, 3)`` (x, y, θ) to this frame's local coordinates."""
        q = np.asarray(q, float).reshape(-1, 3)
        c, s = np.cos(self.phi), np.sin(self.phi)
        dx, dy = q[:, 0] - self.x, q[:, 1] - self.y
        return np.column_stack([c * dx + s * dy, -s * dx + c * dy, q[:, 2] - self.phi])

    def to_world(self, q) -> np.ndarray:
        """Local states ``(n, 3)`` to world coordinates."""
        q = np.asarray(q, float).reshape(-1, 3)
        c, s = np.cos(self.phi), np.sin(self.phi)
        return np.column_stack(
            [self.x + c * q[:, 0] - s * q[:, 1], self.y + s * q[:, 0] + c * q[:, 1], q[:, 2] + self.phi]
        )

    def points_to_world(self, p) -> np.ndarray:
        """Local points ``(n, 2)`` to world coordinates."""
        p = np.asarray(p, float).reshape(-1, 2)
        return self.to_world(np.column_stack([p, np.zeros(len(p))]))[:, :2]
