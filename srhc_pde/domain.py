"""Domains of one leg: a region D (polygon with obstacle holes) and a goal disc E.

A domain file is TOML::

    name = "straight"
    [boundary]
    mesh = "straight.msh"          # any 2D mesh meshio reads, relative to this file
    # or an inline polygon (mm, any orientation), with optional holes:
    # polygon = [[-30, -50], [230, -50], [230, 50], [-30, 50]]
    # holes = [[[50, -10], [70, -10], [70, 10], [50, 10]]]
    [goal]
    center = [200.0, 0.0]          # mm
    radius = 20.0                  # mm

From a mesh, the boundary is the set of edges used by exactly one triangle or
quadrilateral (or, for a mesh of line cells only, the line cells), chained into
loops; the loop enclosing the largest area is the outer boundary, the others are holes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import DomainError, check_keys, read_toml
from .geometry import (
    CIRCLE_TOL,
    Region,
    circle_entry,
    segment_crossing,
    self_intersections,
    signed_area,
)
from .resources import hint, locate

__all__ = ["GoalDisc", "Domain", "load_domain", "read_boundary", "read_boundary_mesh"]


@dataclass(frozen=True)
class GoalDisc:
    """Goal set E = {|p − center| ≤ radius} (mm)."""

    center: tuple[float, float]
    radius: float

    def __post_init__(self):
        c = tuple(float(v) for v in self.center)
        if len(c) != 2 or not all(np.isfinite(c)):
            raise DomainError(f"goal center must be two finite numbers (mm), got {self.center!r}")
        r = float(self.radius)
        if not np.isfinite(r) or r <= 0:
            raise DomainError(f"goal radius must be finite and > 0 mm, got {self.radius!r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)

    def contains(self, points) -> np.ndarray:
        """Mask of ``(n, 2)`` points in the closed disc."""
        p = np.asarray(points, float).reshape(-1, 2)
        return np.hypot(p[:, 0] - self.center[0], p[:, 1] - self.center[1]) <= self.radius

    def on_circle(self, points) -> np.ndarray:
        """Mask of ``(n, 2)`` points on the goal circle to round-off (the tolerance of
        :func:`~srhc_pde.geometry.circle_entry`): whether they enter depends on the heading."""
        p = np.asarray(points, float).reshape(-1, 2)
        r2 = (p[:, 0] - self.center[0]) ** 2 + (p[:, 1] - self.center[1]) ** 2
        return np.abs(r2 - self.radius**2) <= CIRCLE_TOL * self.radius**2


@dataclass(frozen=True)
class Domain:
    """One leg's domain: region, goal disc and a name. Validated on construction."""

    name: str
    region: Region
    goal: GoalDisc
    source: str = field(default="", compare=False)

    def __post_init__(self):
        where = f"domain {self.name!r}" + (f" ({self.source})" if self.source else "")
        for k, loop in enumerate(self.region.loops):
            what = "outer boundary" if k == 0 else f"hole {k}"
            if len(loop) < 3:
                raise DomainError(f"{where}: {what} has {len(loop)} vertices; a polygon needs at least 3")
            if not np.all(np.isfinite(loop)):
                raise DomainError(f"{where}: {what} has non-finite vertex coordinates")
            d = loop - loop[0]
            collinear = np.linalg.matrix_rank(d, tol=1e-9 * max(1.0, float(np.abs(d).max()))) < 2
            bad = [] if collinear else self_intersections(loop)
            if collinear or (not bad and abs(signed_area(loop)) <= 1e-12 * max(1.0, np.ptp(loop) ** 2)):
                raise DomainError(f"{where}: {what} has zero area")
            if bad:
                i, j = bad[0]
                raise DomainError(
                    f"{where}: {what} intersects itself (edges {i} and {j} meet); "
                    "give a simple polygon with vertices in order"
                )
        if self.region.area <= 0:
            raise DomainError(f"{where}: the holes cover the whole region (area {self.region.area:g} mm²)")
        c = np.array([self.goal.center])
        if not self.region.contains(c)[0]:
            raise DomainError(f"{where}: goal center {self.goal.center} is not inside the domain")
        clearance = float(self.region.distance_to_boundary(c)[0])
        if clearance <= self.goal.radius:
            raise DomainError(
                f"{where}: goal disc (center {self.goal.center}, radius {self.goal.radius:g} mm) "
                f"is not inside the domain: the boundary is {clearance:g} mm from its center; "
                f"use a radius below {clearance:g} mm or move the goal"
            )

    def contains(self, points) -> np.ndarray:
        """Mask of ``(n, 2)`` points in D (open region; boundary points may go either way)."""
        return self.region.contains(points)

    def first_event(self, p0: np.ndarray, p1: np.ndarray, goal: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The first boundary event on each segment ``p0 → p1`` (``(n, 2)`` each).

        Returns ``(t, into_goal)``: the fraction of the way along the segment where it first
        crosses a wall or (with ``goal``) enters the goal disc (inf where it does neither), and
        whether that event is the goal. The one boundary-event search of the scheme, the
        boundary-aware evaluation and the Monte Carlo.
        """
        t_wall = segment_crossing(p0, p1, self.region.edges)
        if not goal:
            return t_wall, np.zeros(len(t_wall), dtype=bool)
        t_goal = circle_entry(p0, p1, self.goal.center, self.goal.radius)
        into_goal = np.isfinite(t_goal) & (t_goal <= t_wall)
        return np.where(into_goal, t_goal, t_wall), into_goal

    def to_toml(self, comment: str = "") -> str:
        """The domain as a domain file (polygon form) that :func:`load_domain` reads back."""
        def loop(v):
            return "[" + ", ".join(f"[{x!r}, {y!r}]" for x, y in np.asarray(v, float).tolist()) + "]"

        lines = ([f"# {comment}"] if comment else []) + [f"name = {json.dumps(self.name)}", "", "[boundary]",
                                                          f"polygon = {loop(self.region.outer)}"]
        if self.region.holes:
            lines.append("holes = [" + ", ".join(loop(h) for h in self.region.holes) + "]")
        cx, cy = self.goal.center
        lines += ["", "[goal]", f"center = [{float(cx)!r}, {float(cy)!r}]", f"radius = {float(self.goal.radius)!r}"]
        return "\n".join(lines) + "\n"

    def mirrored_y(self, name: str | None = None) -> "Domain":
        """The domain reflected in the x axis: the left turn becomes the right turn."""
        cx, cy = self.goal.center
        return Domain(name or f"{self.name}-mirrored", self.region.mirrored_y(), GoalDisc((cx, -cy), self.goal.radius))

    def digest(self) -> str:
        """Hash of the geometry (region and goal), for caches and field metadata."""
        import hashlib

        g = f"{self.goal.center[0]:.9f},{self.goal.center[1]:.9f},{self.goal.radius:.9f}"
        return hashlib.sha256((self.region.digest() + g).encode()).hexdigest()[:16]

    def describe(self) -> dict:
        """JSON-able description."""
        return {
            "name": self.name,
            "outer": self.region.outer.tolist(),
            "holes": [h.tolist() for h in self.region.holes],
            "goal_center": list(self.goal.center),
            "goal_radius": self.goal.radius,
            "digest": self.digest(),
        }

    @classmethod
    def from_description(cls, d: dict) -> "Domain":
        """Inverse of :meth:`describe`."""
        return cls(d["name"], Region(np.array(d["outer"]), tuple(np.array(h) for h in d["holes"])),
                   GoalDisc(tuple(d["goal_center"]), d["goal_radius"]))


def _chain_loops(edges: np.ndarray, path: str) -> list[np.ndarray]:
    """Chain undirected vertex-index edges into closed loops of vertex indices."""
    adj: dict[int, list[int]] = {}
    for a, b in edges:
        adj.setdefault(int(a), []).append(int(b))
        adj.setdefault(int(b), []).append(int(a))
    odd = [v for v, n in adj.items() if len(n) != 2]
    if odd:
        raise DomainError(
            f"{path}: the mesh boundary is not a set of closed loops "
            f"(vertex {odd[0]} has {len(adj[odd[0]])} boundary edges, expected 2)"
        )
    loops, seen = [], set()
    for start in adj:
        if start in seen:
            continue
        loop, prev, cur = [start], None, start
        seen.add(start)
        while True:
            a, b = adj[cur]
            nxt = b if a == prev else a
            if nxt == start:
                break
            loop.append(nxt)
            seen.add(nxt)
            prev, cur = cur, nxt
        loops.append(np.array(loop))
    return loops


def _drop_collinear(loop: np.ndarray) -> np.ndarray:
    """Remove vertices that lie on the straight line through their neighbours."""
    keep = []
    n = len(loop)
    for i in range(n):
        a, b, c = loop[i - 1], loop[i], loop[(i + 1) % n]
        cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(cross) > 1e-9 * max(1.0, np.hypot(*(c - a))) ** 2:
            keep.append(i)
    return loop[keep]


def read_boundary_mesh(path) -> Region:
    """Read a 2D mesh with meshio and return its boundary as a :class:`Region`.

    Raises
    ------
    DomainError
        Missing or unreadable file, no 2D cells (or line cells), or a boundary that is
        not a set of closed loops.
    """
    import contextlib
    import io

    import meshio

    path = Path(path)
    if not path.is_file():
        raise DomainError(f"{path}: mesh file not found")
    # .msh is read as gmsh only: meshio would try its ANSYS reader first, which loops forever on a
    # truncated file (found by fuzzing, meshio 5.3)
    file_format = "gmsh" if path.suffix.lower() == ".msh" else None
    try:  # meshio prints progress and errors on stdout and stderr: the message below says it all
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            mesh = meshio.read(path, file_format=file_format)
    except (Exception, SystemExit) as exc:  # meshio raises many types (even SystemExit) for unreadable files
        raise DomainError(f"{path}: meshio cannot read this mesh{' as gmsh' if file_format else ''} "
                          f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None
    pts = np.asarray(mesh.points, float)
    if pts.ndim != 2 or pts.shape[1] < 2 or len(pts) == 0:
        raise DomainError(f"{path}: the mesh has no points")
    if pts.shape[1] > 2 and np.ptp(pts[:, 2]) > 1e-9 * max(1.0, np.ptp(pts[:, :2])):
        raise DomainError(f"{path}: the mesh is not planar (z varies); give a 2D mesh in the x-y plane")
    pts = pts[:, :2]
    faces = [c.data for c in mesh.cells if c.type in ("triangle", "quad", "polygon")]
    lines = [c.data for c in mesh.cells if c.type == "line"]
    for cells in faces + lines:
        if cells.size and (cells.min() < 0 or cells.max() >= len(pts)):
            raise DomainError(f"{path}: the mesh's cells refer to points it does not have "
                              f"(indices {int(cells.min())}..{int(cells.max())}, {len(pts)} points)")
    if faces:
        e = np.concatenate([np.concatenate([f[:, [i, (i + 1) % f.shape[1]]] for i in range(f.shape[1])]) for f in faces])
        e = np.sort(e, axis=1)
        uniq, counts = np.unique(e, axis=0, return_counts=True)
        edges = uniq[counts == 1]
    elif lines:
        edges = np.unique(np.sort(np.concatenate(lines), axis=1), axis=0)
    else:
        kinds = sorted({c.type for c in mesh.cells}) or ["none"]
        raise DomainError(
            f"{path}: no 2D cells (triangle, quad, polygon) or line cells in the mesh; found {', '.join(kinds)}"
        )
    loops = [_drop_collinear(pts[idx]) for idx in _chain_loops(edges, str(path))]
    if not loops:
        raise DomainError(f"{path}: the mesh has no boundary (every edge is shared by two cells)")
    areas = [abs(signed_area(lp)) for lp in loops]
    k = int(np.argmax(areas))
    return Region(loops[k], tuple(lp for i, lp in enumerate(loops) if i != k))


def read_boundary(boundary: dict, path: Path) -> Region:
    """The region of a ``[boundary]`` table with ``mesh = FILE`` (relative to ``path``) or
    ``polygon = [[x, y], ...]`` and optional ``holes`` (mm)."""
    if "mesh" in boundary:
        return read_boundary_mesh(path.parent / str(boundary["mesh"]))
    holes = tuple(_polygon(h, path, f"boundary.holes[{i}]") for i, h in enumerate(boundary.get("holes", [])))
    return Region(_polygon(boundary["polygon"], path, "boundary.polygon"), holes)


def _polygon(value, path, key) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise DomainError(f"{path}: {key} must be a list of [x, y] pairs in mm") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise DomainError(f"{path}: {key} must be a list of [x, y] pairs in mm, got shape {arr.shape}")
    return arr


def load_domain(path) -> Domain:
    """Load a domain from its TOML file.

    Parameters
    ----------
    path : str or Path
        The TOML file (see the module docstring for the format), or the name of a built-in
        domain (``"straight"``, ``"left"``, ``"right"``; :mod:`srhc_pde.resources`).

    Returns
    -------
    Domain

    Raises
    ------
    DomainError
        With the file name and the problem: missing or unreadable file, missing keys,
        mesh problems, bad geometry, goal disc not inside the domain.
    """
    path = locate(path, "domain")
    data = read_toml(path, "domain file", DomainError, hint("domain"))
    check_keys(data, ("name", "boundary", "goal"), str(path), DomainError)
    name = data.get("name", path.stem)
    boundary = data.get("boundary")
    if not isinstance(boundary, dict):
        raise DomainError(f"{path}: missing [boundary] table (with 'mesh = FILE' or 'polygon = [[x, y], ...]')")
    check_keys(boundary, ("mesh", "polygon", "holes"), f"{path} [boundary]", DomainError)
    if ("mesh" in boundary) == ("polygon" in boundary):
        raise DomainError(f"{path}: [boundary] needs exactly one of 'mesh' or 'polygon'")
    region = read_boundary(boundary, path)
    goal = data.get("goal")
    check_keys(goal, ("center", "radius"), f"{path} [goal]", DomainError)
    if not isinstance(goal, dict) or "center" not in goal or "radius" not in goal:
        raise DomainError(f"{path}: missing [goal] table with 'center = [x, y]' and 'radius' (mm)")
    try:
        disc = GoalDisc(tuple(goal["center"]), goal["radius"])
    except (TypeError, ValueError) as exc:
        raise DomainError(f"{path}: {exc}") from None
    return Domain(str(name), region, disc, source=str(path))
