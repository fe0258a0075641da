"""Domain files: a leg's region D and goal disc E from TOML, the boundary from a 2D mesh (meshio).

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

import contextlib
import io
from pathlib import Path

import numpy as np

from ..core.domain import Domain, GoalDisc
from ..core.errors import DomainError, check_keys, one_line, read_toml
from ..core.geometry import Region, signed_area
from ..core.resources import hint, locate

__all__ = ["load_domain", "read_boundary", "read_boundary_mesh"]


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
    import meshio  # only here: the rest of the package reads polygons without it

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
                          f"({type(exc).__name__}: {one_line(exc)})") from None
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
        domain (``"straight"``, ``"left"``, ``"right"``; :mod:`srhc_pde.core.resources`).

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
